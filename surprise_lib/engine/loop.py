"""Many runs in one process: :class:`BatchLoop` and :func:`run_batch`.

Configurations that differ only in ``seed``, ``eta0_teacher``,
``eta0_student`` and ``method`` between ``ours`` and ``surprise`` (which
differ only in eta0_S) train as one batch. Each member builds exactly what a
run alone builds (its environments, samplers, networks, dynamics models and
random streams, seeded from its own seed); the networks are then stacked
(:mod:`surprise_lib.learning.stacked`, :mod:`surprise_lib.learning.stacked_dynamics`) and every
learning step of the epoch runs once for all members
(:mod:`surprise_lib.engine.learners`, :mod:`surprise_lib.learning.bc`), and each agent's
environments are one batched environment for all members (:mod:`surprise_lib.engine.sampler`).

A member's history is bit-identical whether it trains alone or beside others
(``tests/test_loop.py``): every batch carries a ballast member, a twin of
its first that is trained and never reported (:mod:`surprise_lib.learning.stacked`
says why). ``ballast=False`` drops it for a quicker interactive run, whose
history then differs from the exact one in float rounding only (about 1e-7 in
the first epoch's numbers, growing as training amplifies it; tested).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pandas as pd
import torch

from surprise_lib.core import allocator, checks
from surprise_lib.engine.config import TeachingConfig
from surprise_lib.engine.learners import stack_field, update_learners
from surprise_lib.engine.members import (
    COLUMNS,
    check_batchable,
    check_same_spaces,
    generator_states,
    sampler,
    stack_members,
)
from surprise_lib.engine.rollout import Batch
from surprise_lib.engine.training import train
from surprise_lib.learning.bc import clone_students
from surprise_lib.learning.dynamics import GaussianDynamics
from surprise_lib.learning.stacked import MemberAdam, StackedPolicy, StackedValue
from surprise_lib.learning.stacked_dynamics import StackedDynamics
from surprise_lib.learning.surprise import shaped_reward, surprise_weight


def _mean(values: list[float]) -> float:
    """The mean of the numbers in ``values`` that are not NaN (NaN if none is)."""
    values = [v for v in values if v == v]
    return float(np.mean(values)) if values else float("nan")


class BatchLoop:
    """The state of M runs trained together, advanced one epoch at a time.

    ``rows[m]`` is member m's history so far; :meth:`member_policies` and
    :meth:`member_models` give its current Teacher and Student and their
    dynamics models as single-run modules, and ``last_batches[m]`` and
    ``last_student_batches[m]`` its latest experience. ``ballast`` (on by
    default, and always for runs written to a results folder) makes every
    member's history independent of its batch-mates, a batch of one included.

    The chapters look inside a run through a batch of one
    (``BatchLoop([cfg], ballast=False)``, member 0), and chapter 7 builds
    :meth:`epoch` by hand from the same parts and checks it against this one.
    """

    def __init__(self, configs: list[TeachingConfig], ballast: bool = True) -> None:
        check_batchable(configs)
        if not isinstance(ballast, bool):
            raise TypeError(f"ballast must be True or False, got {ballast!r}")
        allocator.reuse_freed_memory()
        self.configs = list(configs)
        self.ballast = ballast
        cfg = configs[0]
        self.settings = cfg
        self._start = time.perf_counter()
        self.steps_per_env = cfg.batch_size // cfg.num_envs
        self.members = ms = stack_members(self.configs, ballast)  # the real ones (+ ballast)
        self.teacher_sampler = sampler(self.configs, ms, "teacher")
        self.teacher = StackedPolicy([m.teacher for m in ms])
        self.value_fn = StackedValue([m.value_fn for m in ms])
        s = cfg.teacher
        self.value_optimizer = MemberAdam(self.value_fn.parameters(), lr=s.value.lr)
        self.policy_optimizer = (
            MemberAdam(self.teacher.parameters(), lr=s.ppo.lr) if cfg.method == "ppo" else None
        )
        self.has_student = cfg.has_student
        if self.has_student:
            self.student_sampler = sampler(self.configs, ms, "student")
            check_same_spaces(cfg, self.teacher_sampler.envs, self.student_sampler.envs)
            self.teacher_model = StackedDynamics([m.teacher_model for m in ms])
            self.student_model = StackedDynamics([m.student_model for m in ms])
            self.student = StackedPolicy([m.student for m in ms])
            self.bc_optimizer = MemberAdam(self.student.parameters(), lr=cfg.student.lr)
        self.eta_student = [m.cfg.eta0_student for m in ms]
        self.student_fitted = False
        self.rows: list[list[dict[str, float]]] = [[] for _ in ms]
        self.last_batches: list[Batch] = []
        self.last_student_batches: list[Batch] = []

    @property
    def epochs_done(self) -> int:
        return len(self.rows[0])

    def member_policies(self, m: int) -> dict[str, torch.nn.Module]:
        """Member ``m``'s current Teacher (and Student) policies as single-run modules."""
        member = self.members[m]
        self.teacher.write_member(m, member.teacher)
        policies = {"teacher": member.teacher}
        if self.has_student:
            self.student.write_member(m, member.student)
            policies["student"] = member.student
        return policies

    def member_models(self, m: int) -> dict[str, GaussianDynamics]:
        """Member ``m``'s Teacher and Student dynamics models now, each as a new
        single-run model (:meth:`StackedDynamics.member
        <surprise_lib.learning.stacked_dynamics.StackedDynamics.member>`); empty for the
        methods without a Student."""
        if not self.has_student:
            return {}
        return {"teacher": self.teacher_model.member(m), "student": self.student_model.member(m)}

    # ------------------------------------------------------------------ one epoch
    def _collect(self, sampler, policy: StackedPolicy) -> list[Batch]:
        """The real members' batches, and the first's again for the ballast.

        The ballast only has to hold its tensor positions: no value of its
        ever reaches a real member's arithmetic, so it learns from the first
        member's experience instead of stepping environments of its own."""
        batches = sampler.collect(policy, self.steps_per_env)
        return batches + batches[:1] * (len(self.members) - len(batches))

    def epoch(self) -> list[dict[str, float]]:
        """One epoch of every member; returns (and records) the real members' rows."""
        ms = self.members
        batches = self._collect(self.teacher_sampler, self.teacher)
        self.last_batches = batches[: len(self.configs)]
        rows = [
            self._teacher_row(len(r), m, b) for r, m, b in zip(self.rows, ms, batches, strict=True)
        ]
        obs, act = stack_field(batches, "obs"), stack_field(batches, "act")
        rewards = self._shaped_reward(batches, rows) if self.has_student else None
        stats = self.update_teachers(batches, rewards)
        for row, values in zip(rows, stats, strict=True):
            row.update(values)
        if self.has_student:
            self._teach_students(obs, act, rows)
        elapsed = time.perf_counter() - self._start
        for history, row in zip(self.rows, rows, strict=True):
            row["wall_time_s"] = elapsed
            history.append(row)
        return rows[: len(self.configs)]

    def _teacher_row(self, epoch: int, member, batch: Batch) -> dict[str, float]:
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
        """Fit the Teachers' models; the (M, T*N) shaped rewards
        (:func:`surprise_lib.learning.surprise.shaped_reward`, for M members at once)."""
        obs, env_act, next_obs = (stack_field(batches, n) for n in ("obs", "env_act", "next_obs"))
        self.teacher_model.fit(obs, env_act, next_obs)
        cfgs = [m.cfg for m in self.members]
        eta_t = [
            surprise_weight(c.eta0_teacher, b.reward, absolute=c.eta_uses_abs)
            for c, b in zip(cfgs, batches, strict=True)
        ]
        # Before the Students' models have seen any data their KL is noise: leave it out.
        fitted = self.student_fitted
        shaped = shaped_reward(
            self.teacher_model,
            self.student_model if fitted else None,
            obs, env_act, next_obs, stack_field(batches, "reward"),
            eta_teacher=eta_t,
            eta_student=self.eta_student if fitted else [0.0] * len(cfgs),
            n_samples=self.settings.kl_samples,
            generators=[m.kl_generator for m in self.members],
        )  # fmt: skip
        surprise_s = shaped.student_surprise
        intrinsic = shaped.intrinsic
        for m, row in enumerate(rows):
            row.update(
                teacher_surprise=shaped.teacher_surprise[m].mean().item(),
                student_surprise=surprise_s[m].mean().item()
                if surprise_s is not None
                else float("nan"),
                eta_teacher=eta_t[m],
                eta_student=self.eta_student[m],
                intrinsic_reward=intrinsic[m].mean().item(),
            )
        return shaped.reward

    def update_teachers(
        self, batches: list[Batch], rewards: torch.Tensor | None = None
    ) -> list[dict[str, float]]:
        """GAE, one TRPO (or PPO) step and the value fit for every Teacher, on
        each member's ``batches[m]`` (the ballast's included) with ``rewards``
        (M, T*N) in place of the extrinsic rewards (the shaped reward; None:
        the extrinsic ones). Returns each member's step statistics
        (:func:`surprise_lib.engine.learners.update_learners`)."""
        return update_learners(
            self.teacher, self.value_fn, self.value_optimizer, self.policy_optimizer,
            batches, rewards, self.settings.teacher,
            [m.learner_generator for m in self.members],
        )  # fmt: skip

    def _teach_students(self, obs: torch.Tensor, act: torch.Tensor, rows: list[dict]) -> None:
        """Behaviour cloning of each member's Teacher, then the Students' own batches
        and model fits."""
        cfg = self.settings
        generators = [m.clone_generator for m in self.members]
        losses = clone_students(self.student, self.bc_optimizer, obs, act, cfg.student, generators)
        batches = self._collect(self.student_sampler, self.student)
        self.last_student_batches = batches[: len(self.configs)]
        self.student_model.fit(*(stack_field(batches, n) for n in ("obs", "env_act", "next_obs")))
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

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything the next epoch reads (``torch.load(..., weights_only=True)``
        reads it back): the stacked networks and optimisers, the samplers, every
        member's generators, the weights and the rows so far."""
        state: dict[str, Any] = {
            "teacher": self.teacher.state_dict(),
            "value_fn": self.value_fn.state_dict(),
            "value_optimizer": self.value_optimizer.state_dict(),
            "teacher_sampler": self.teacher_sampler.state_dict(),
            "generators": [generator_states(m) for m in self.members],
            "eta_student": list(self.eta_student),
            "student_fitted": self.student_fitted,
            "rows": [[dict(r) for r in rows] for rows in self.rows],
        }
        if self.policy_optimizer is not None:
            state["policy_optimizer"] = self.policy_optimizer.state_dict()
        if self.has_student:
            state.update(
                teacher_model=self.teacher_model.state_dict(),
                student_model=self.student_model.state_dict(),
                student=self.student.state_dict(),
                bc_optimizer=self.bc_optimizer.state_dict(),
                student_sampler=self.student_sampler.state_dict(),
            )
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state_dict`'s output (the same configurations)."""
        if len(state["rows"]) != len(self.members):
            raise ValueError(
                f"the saved batch holds {len(state['rows'])} trained members (ballast "
                f"included), this one {len(self.members)} (ballast={self.ballast})"
            )
        self.teacher.load_state_dict(state["teacher"])
        self.value_fn.load_state_dict(state["value_fn"])
        self.value_optimizer.load_state_dict(state["value_optimizer"])
        self.teacher_sampler.load_state_dict(state["teacher_sampler"])
        for member, saved in zip(self.members, state["generators"], strict=True):
            for name, generator_state in saved.items():
                getattr(member, name).set_state(generator_state)
        self.eta_student = [float(e) for e in state["eta_student"]]
        self.student_fitted = bool(state["student_fitted"])
        self.rows = [[dict(r) for r in rows] for rows in state["rows"]]
        if self.policy_optimizer is not None:
            self.policy_optimizer.load_state_dict(state["policy_optimizer"])
        if self.has_student:
            self.teacher_model.load_state_dict(state["teacher_model"])
            self.student_model.load_state_dict(state["student_model"])
            self.student.load_state_dict(state["student"])
            self.bc_optimizer.load_state_dict(state["bc_optimizer"])
            self.student_sampler.load_state_dict(state["student_sampler"])
        elapsed = self.rows[0][-1]["wall_time_s"] if self.rows[0] else 0.0
        self._start = time.perf_counter() - elapsed

    def histories(self) -> list[pd.DataFrame]:
        """Every member's rows so far, each a table with :data:`COLUMNS`."""
        return [
            pd.DataFrame(rows).reindex(columns=COLUMNS) for rows in self.rows[: len(self.configs)]
        ]


def run_batch(
    configs: list[TeachingConfig],
    progress: bool = True,
    torch_threads: int = 1,
    ballast: bool = True,
) -> list[pd.DataFrame]:
    """Train ``configs`` as one batch; one history per config, in order, each in
    the format of :func:`surprise_lib.engine.teaching.run`.

    Members may differ in ``seed``, ``eta0_teacher``, ``eta0_student`` and in
    ``method`` between ``ours`` and ``surprise``; any other difference, an
    empty list or two identical members raise ``ValueError``. ``progress``
    shows one tqdm bar for the batch; ``torch_threads`` is torch's intra-op
    thread count during the run; ``ballast`` (see :class:`BatchLoop`) keeps each
    history independent of the batch's other members, bit for bit.
    """
    check_batchable(configs)
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(checks.integer("torch_threads", torch_threads))
    try:
        loop = BatchLoop(configs, ballast)
        cfg = configs[0]
        desc = (
            f"{cfg.experiment}/{cfg.method}/seed {cfg.seed}"
            if len(configs) == 1
            else f"{cfg.experiment}: {len(configs)} runs"
        )
        train(loop, cfg.epochs, progress=progress, desc=desc)
        return loop.histories()
    finally:
        torch.set_num_threads(previous_threads)
