"""Many runs in one process: :class:`BatchLoop` and :func:`run_batch`.

Configurations that differ only in ``seed``, ``eta0_teacher``,
``eta0_student`` and ``method`` between ``ours`` and ``surprise`` (which
differ only in eta0_S) train as one batch. Each member builds exactly what a
run alone builds (its environments, samplers, networks, dynamics models and
random streams, seeded from its own seed); the networks are then stacked
(:mod:`surprise_lib.stacked`, :mod:`surprise_lib.stacked_dynamics`) and every
learning step of the epoch runs once for all members
(:mod:`surprise_lib.stacked_updates`), and each agent's environments are one
batched environment for all members (:mod:`surprise_lib.stacked_rollout`).

A member's history is bit-identical whether it trains alone or beside others
(``tests/test_batching.py``).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pandas as pd
import torch
from gymnasium import spaces
from torch.distributions import kl_divergence
from tqdm.auto import tqdm

from surprise_lib import checks, seeding
from surprise_lib.config import TeachingConfig
from surprise_lib.dynamics import GaussianDynamics
from surprise_lib.learning import gae
from surprise_lib.policies import ValueFunction, make_policy
from surprise_lib.rollout import Batch, make_vec_env
from surprise_lib.settings import flatten
from surprise_lib.stacked import StackedPolicy, StackedValue
from surprise_lib.stacked_dynamics import StackedDynamics
from surprise_lib.stacked_rollout import StackedSampler
from surprise_lib.stacked_updates import (
    centre,
    clone_students,
    fit_values,
    ppo_steps,
    trpo_steps,
)
from surprise_lib.surprise import surprise_weight

#: The columns of a run's history, in order (documented in :func:`surprise_lib.teaching.run`).
COLUMNS = [
    "epoch", "teacher_env_steps", "student_env_steps", "wall_time_s",
    "teacher_return", "student_return", "teacher_success_rate", "student_success_rate",
    "teacher_episodes", "student_episodes", "teacher_surprise", "student_surprise",
    "eta_teacher", "eta_student", "intrinsic_reward", "teacher_mean_abs_action",
    "bc_loss", "policy_kl", "trpo_backtracks", "trpo_accepted", "value_loss",
]  # fmt: skip

#: The settings in which the members of one batch may differ.
MAY_DIFFER = ("seed", "eta0_teacher", "eta0_student", "method")


def check_batchable(configs: list[TeachingConfig]) -> None:
    """Raise ``ValueError`` unless ``configs`` can train as one batch: at least
    one, no two alike, and differing only in :data:`MAY_DIFFER` (``method``
    only between ours and surprise)."""
    if not isinstance(configs, (list, tuple)) or not configs:
        raise ValueError(f"run_batch needs a non-empty list of TeachingConfigs, got {configs!r}")
    for cfg in configs:
        if not isinstance(cfg, TeachingConfig):
            raise TypeError(f"every member must be a TeachingConfig, got {type(cfg).__name__}")
    flat = [flatten(cfg.to_dict()) for cfg in configs]
    for name in flat[0]:
        values = [f[name] for f in flat]
        if name not in MAY_DIFFER and any(v != values[0] for v in values):
            raise ValueError(
                f"members of a batch must share {name!r}, got {sorted(set(map(repr, values)))}"
            )
    methods = {cfg.method for cfg in configs}
    if len(methods) > 1 and not methods <= {"ours", "surprise"}:
        raise ValueError(
            f"members of a batch may mix methods only between 'ours' and 'surprise', "
            f"got {sorted(methods)}"
        )
    seen: dict[str, int] = {}
    for i, cfg in enumerate(configs):
        key = cfg.to_json()
        if key in seen:
            raise ValueError(f"members {seen[key]} and {i} of the batch are identical: {key}")
        seen[key] = i


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else float("nan")


def _stack(batches: list[Batch], name: str) -> torch.Tensor:
    """One field of M batches as (M, T*N, ...)."""
    return torch.stack([b.flat(name) for b in batches])


def _dynamics(cfg: TeachingConfig, envs, stream) -> GaussianDynamics:
    act_space = envs.single_action_space
    discrete = isinstance(act_space, spaces.Discrete)
    return GaussianDynamics(
        envs.single_observation_space.shape[0],
        int(act_space.n) if discrete else act_space.shape[0],
        discrete_actions=discrete,
        settings=cfg.dynamics,
        seed=seeding.int_seed(stream),
    )


class _Member:
    """What one member owns and does not share: its seeds, generators, and
    single-run modules (built as a run alone builds them, then stacked; they
    receive the member's final weights through :meth:`BatchLoop.member_policies`)."""

    def __init__(self, cfg: TeachingConfig, obs_space, act_space, envs) -> None:
        self.cfg = cfg
        streams = self.streams = seeding.streams(cfg.seed)
        self.kl_generator = seeding.torch_generator(streams["kl_samples"])
        with seeding.torch_seeded(streams["teacher_init"]):
            self.teacher = make_policy(obs_space, act_space, cfg.teacher.policy_hidden)
            self.value_fn = ValueFunction(obs_space.shape[0], cfg.teacher.value.hidden_sizes)
        self.learner_generator = seeding.torch_generator(streams["learner_batches"])
        self.student = self.clone_generator = None
        self.teacher_model = self.student_model = None
        if cfg.has_student:
            self.teacher_model = _dynamics(cfg, envs, streams["teacher_model"])
            self.student_model = _dynamics(cfg, envs, streams["student_model"])
            with seeding.torch_seeded(streams["student_init"]):
                self.student = make_policy(obs_space, act_space, cfg.student.policy_hidden)
            self.clone_generator = seeding.torch_generator(streams["clone_batches"])

    def seeds(self, agent: str) -> tuple[Any, int]:
        """The action stream and reset seed of ``agent``'s sampler ("teacher" or "student")."""
        return self.streams[f"{agent}_actions"], seeding.int_seed(self.streams[f"{agent}_resets"])


def _sampler(configs: list[TeachingConfig], members: list[_Member], agent: str) -> StackedSampler:
    cfg = configs[0]
    seeds = [m.seeds(agent) for m in members]
    kwargs = cfg.teacher_env_kwargs if agent == "teacher" else cfg.student_env_kwargs
    return StackedSampler(
        cfg.env_id, cfg.num_envs, kwargs, [a for a, _ in seeds], [r for _, r in seeds]
    )


class BatchLoop:
    """The state of M runs trained together, advanced one epoch at a time.

    ``rows[m]`` is member m's history so far; :meth:`member_policies` gives
    its current Teacher and Student as single-run modules.
    """

    def __init__(self, configs: list[TeachingConfig]) -> None:
        check_batchable(configs)
        self.configs = list(configs)
        cfg = configs[0]
        self.settings = cfg
        self._start = time.perf_counter()
        self.steps_per_env = cfg.batch_size // cfg.num_envs
        probe = make_vec_env(cfg.env_id, 1, **cfg.teacher_env_kwargs)
        obs_space, act_space = probe.single_observation_space, probe.single_action_space
        # The ballast: a twin of the first member, trained last and never reported
        # (see surprise_lib.stacked on why every batch needs one).
        trained = [*configs, configs[0]]
        self.members = ms = [_Member(c, obs_space, act_space, probe) for c in trained]
        probe.close()
        self.teacher_sampler = _sampler(self.configs, ms, "teacher")
        self.teacher = StackedPolicy([m.teacher for m in ms])
        self.value_fn = StackedValue([m.value_fn for m in ms])
        s = cfg.teacher
        self.value_optimizer = torch.optim.Adam(
            self.value_fn.parameters(), lr=s.value.lr, fused=True
        )
        self.policy_optimizer = (
            torch.optim.Adam(self.teacher.parameters(), lr=s.ppo.lr, fused=True)
            if cfg.method == "ppo"
            else None
        )
        self.has_student = cfg.has_student
        if self.has_student:
            self.student_sampler = _sampler(self.configs, ms, "student")
            _check_same_spaces(cfg, self.teacher_sampler.envs, self.student_sampler.envs)
            self.teacher_model = StackedDynamics([m.teacher_model for m in ms])
            self.student_model = StackedDynamics([m.student_model for m in ms])
            self.student = StackedPolicy([m.student for m in ms])
            self.bc_optimizer = torch.optim.Adam(
                self.student.parameters(), lr=cfg.student.lr, fused=True
            )
        self.eta_student = [c.eta0_student for c in trained]
        self.student_fitted = False
        self.rows: list[list[dict[str, float]]] = [[] for _ in trained]

    def member_policies(self, m: int) -> dict[str, torch.nn.Module]:
        """Member ``m``'s current Teacher (and Student) policies as single-run modules."""
        member = self.members[m]
        self.teacher.write_member(m, member.teacher)
        policies = {"teacher": member.teacher}
        if self.has_student:
            self.student.write_member(m, member.student)
            policies["student"] = member.student
        return policies

    # ------------------------------------------------------------------ one epoch
    def epoch(self) -> list[dict[str, float]]:
        """One epoch of every member; returns (and records) the real members' rows."""
        ms = self.members
        batches = self.teacher_sampler.collect(self.teacher, self.steps_per_env)
        rows = [
            self._teacher_row(len(r), m, b) for r, m, b in zip(self.rows, ms, batches, strict=True)
        ]
        obs, act = _stack(batches, "obs"), _stack(batches, "act")
        rewards = self._shaped_reward(batches, rows) if self.has_student else None
        stats = self._update_teacher(batches, obs, act, rewards)
        for row, values in zip(rows, stats, strict=True):
            row.update(values)
        if self.has_student:
            self._teach_students(obs, act, rows)
        elapsed = time.perf_counter() - self._start
        for history, row in zip(self.rows, rows, strict=True):
            row["wall_time_s"] = elapsed
            history.append(row)
        return rows[:-1]

    def _teacher_row(self, epoch: int, member: _Member, batch: Batch) -> dict[str, float]:
        row = {
            "epoch": epoch,
            "teacher_env_steps": self.teacher_sampler.total_steps,
            "teacher_return": _mean(batch.episode_returns),
            "teacher_success_rate": _mean([float(s) for s in batch.episode_success]),
            "teacher_episodes": len(batch.episode_returns),
        }
        if batch.env_act.is_floating_point():
            row["teacher_mean_abs_action"] = batch.env_act.abs().mean().item()
        return row

    def _shaped_reward(self, batches: list[Batch], rows: list[dict]) -> torch.Tensor:
        """Fit the Teachers' models; the (M, T*N) shaped rewards."""
        obs, env_act, next_obs = (_stack(batches, n) for n in ("obs", "env_act", "next_obs"))
        reward = _stack(batches, "reward")
        self.teacher_model.fit(obs, env_act, next_obs)
        cfgs = [m.cfg for m in self.members]
        eta_t = [
            surprise_weight(c.eta0_teacher, b.reward, absolute=c.eta_uses_abs)
            for c, b in zip(cfgs, batches, strict=True)
        ]
        # Before the Students' models have seen any data their KL is noise: leave it out.
        eta_s = self.eta_student if self.student_fitted else [0.0] * len(cfgs)
        with torch.no_grad():
            obs_t, act_t = self.teacher_model.encode(obs, env_act)
            p_teacher = self.teacher_model.distribution(obs_t, act_t)
            surprise_t = -p_teacher.log_prob(next_obs)
            shaped = reward + torch.tensor(eta_t).unsqueeze(1) * surprise_t
            surprise_s = None
            if self.student_fitted:
                p_student = self.student_model.distribution(obs_t, act_t)
                surprise_s = self._student_surprise(p_teacher, p_student)
                shaped = shaped - torch.tensor(eta_s).unsqueeze(1) * surprise_s
        intrinsic = shaped - reward
        for m, row in enumerate(rows):
            row.update(
                teacher_surprise=surprise_t[m].mean().item(),
                student_surprise=surprise_s[m].mean().item()
                if surprise_s is not None
                else float("nan"),
                eta_teacher=eta_t[m],
                eta_student=self.eta_student[m],
                intrinsic_reward=intrinsic[m].mean().item(),
            )
        return shaped

    def _student_surprise(self, p_teacher, p_student) -> torch.Tensor:
        """KL(P_T || P_S) per transition, exact or by each member's own samples."""
        k = self.settings.kl_samples
        if k is None:
            return kl_divergence(p_teacher, p_student)
        mean, std = p_teacher.base_dist.loc, p_teacher.base_dist.scale
        noise = torch.stack(
            [torch.randn((k, *mean.shape[1:]), generator=m.kl_generator) for m in self.members],
            dim=1,
        )
        x = mean + std * noise  # (k, M, N, obs_dim)
        return (p_teacher.log_prob(x) - p_student.log_prob(x)).mean(dim=0)

    def _update_teacher(self, batches, obs, act, rewards) -> list[dict[str, float]]:
        """GAE, one TRPO (or PPO) step and the value fit for every Teacher."""
        t, n = batches[0].reward.shape
        m_count = len(batches)
        rewards = _stack(batches, "reward") if rewards is None else rewards
        with torch.no_grad():
            values = self.value_fn(obs)
            next_values = self.value_fn(_stack(batches, "next_obs"))

        def time_major(x: torch.Tensor) -> torch.Tensor:
            return x.reshape(m_count, t, n).transpose(0, 1).reshape(t, m_count * n)

        terminated = torch.cat([b.terminated for b in batches], dim=1)
        done = torch.cat([b.done for b in batches], dim=1)
        s = self.settings.teacher
        advantages, returns = gae(
            time_major(rewards), time_major(values), time_major(next_values),
            terminated, done, gamma=s.gamma, gae_lambda=s.gae_lambda,
        )  # fmt: skip

        def member_major(x: torch.Tensor) -> torch.Tensor:
            return x.reshape(t, m_count, n).transpose(0, 1).reshape(m_count, t * n)

        adv = centre(member_major(advantages))
        generators = [m.learner_generator for m in self.members]
        if self.settings.method == "ppo":
            ppo_steps(self.teacher, self.policy_optimizer, obs, act, adv, s.ppo, generators)
            stats = [
                {
                    "policy_kl": float("nan"),
                    "trpo_backtracks": float("nan"),
                    "trpo_accepted": float("nan"),
                }
            ] * m_count
        else:
            step = trpo_steps(self.teacher, obs, act, adv, s.trpo)
            stats = [
                {"policy_kl": step.kl[m].item(), "trpo_backtracks": float(step.backtracks[m]), "trpo_accepted": float(step.accepted[m])}
                for m in range(m_count)
            ]  # fmt: skip
        value_loss = fit_values(
            self.value_fn, self.value_optimizer, obs, member_major(returns), s.value, generators
        )
        return [dict(row, value_loss=value_loss[m].item()) for m, row in enumerate(stats)]

    def _teach_students(self, obs: torch.Tensor, act: torch.Tensor, rows: list[dict]) -> None:
        """Behaviour cloning of each member's Teacher, then the Students' own batches
        and model fits."""
        cfg = self.settings
        generators = [m.clone_generator for m in self.members]
        losses = clone_students(self.student, self.bc_optimizer, obs, act, cfg.student, generators)
        batches = self.student_sampler.collect(self.student, self.steps_per_env)
        self.student_model.fit(*(_stack(batches, n) for n in ("obs", "env_act", "next_obs")))
        self.student_fitted = True
        for m, (member, batch, row) in enumerate(zip(self.members, batches, rows, strict=True)):
            c = member.cfg
            self.eta_student[m] = surprise_weight(
                c.eta0_student, batch.reward, absolute=c.eta_uses_abs
            )
            row.update(
                bc_loss=losses[m, -1].item(),
                student_return=_mean(batch.episode_returns),
                student_success_rate=_mean([float(s) for s in batch.episode_success]),
                student_episodes=len(batch.episode_returns),
                student_env_steps=self.student_sampler.total_steps,
            )

    def histories(self) -> list[pd.DataFrame]:
        """Every member's rows so far, each a table with :data:`COLUMNS`."""
        return [pd.DataFrame(rows).reindex(columns=COLUMNS) for rows in self.rows[:-1]]


def run_batch(
    configs: list[TeachingConfig], progress: bool = True, torch_threads: int = 1
) -> list[pd.DataFrame]:
    """Train ``configs`` as one batch; one history per config, in order, each in
    the format of :func:`surprise_lib.teaching.run`.

    Members may differ in ``seed``, ``eta0_teacher``, ``eta0_student`` and in
    ``method`` between ``ours`` and ``surprise``; any other difference, an
    empty list or two identical members raise ``ValueError``. ``progress``
    shows one tqdm bar for the batch; ``torch_threads`` is torch's intra-op
    thread count during the run.
    """
    check_batchable(configs)
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(checks.integer("torch_threads", torch_threads))
    try:
        loop = BatchLoop(configs)
        cfg = configs[0]
        desc = f"{cfg.experiment}: {len(configs)} runs"
        with tqdm(total=cfg.epochs, desc=desc, disable=not progress, leave=False) as bar:
            for _ in range(cfg.epochs):
                rows = loop.epoch()
                bar.update()
                bar.set_postfix(T=f"{np.nanmean([r['teacher_return'] for r in rows]):.1f}")
        return loop.histories()
    finally:
        torch.set_num_threads(previous_threads)


def _check_same_spaces(cfg: TeachingConfig, teacher_envs, student_envs) -> None:
    pairs = (
        (teacher_envs.single_observation_space, student_envs.single_observation_space),
        (teacher_envs.single_action_space, student_envs.single_action_space),
    )
    if any(t != s for t, s in pairs):
        raise ValueError(
            f"Teacher and Student spaces differ in {cfg.experiment!r}: "
            f"{pairs[0][0]}/{pairs[1][0]} vs {pairs[0][1]}/{pairs[1][1]}"
        )
