"""The Teacher-Student loop of the paper, and its baselines, as one entry point.

One epoch (DESIGN §3 / the paper's Section 3):

1. the Teacher collects a batch in its own environment;
2. its dynamics model is fitted on that batch;
3. each transition gets the intrinsic reward
   ``eta_T * (-log P_T(s'|s,a)) - eta_S * KL(P_T(.|s,a) || P_S(.|s,a))``;
4. one TRPO step on ``r_e + r_i`` (the intrinsic part enters the advantages only);
5. the Student clones the Teacher's demonstrations (the batch's states and actions);
6. the Student collects a batch in *its* environment;
7. the Student's dynamics model is fitted on it;
8. ``eta_T`` and ``eta_S`` are rescaled by each side's mean extrinsic reward.

``method="surprise"`` is the same loop with ``eta0_student = 0`` (Achiam and
Sastry's surprise maximisation, with a Student cloning that Teacher);
``"trpo"`` and ``"ppo"`` train the Teacher alone on the extrinsic reward.

    >>> from surprise_lib.teaching import TeachingConfig, run
    >>> history = run(TeachingConfig(experiment="mountaincar-power", method="ours", seed=0))
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
import torch
from gymnasium import spaces
from tqdm.auto import tqdm

from surprise_lib.agent import PolicyLearner
from surprise_lib.bc import behaviour_clone
from surprise_lib.dynamics import GaussianDynamics
from surprise_lib.envs import CARTPOLE, EPISODE_STEPS, HALFCHEETAH, HETEROGENEITY, MOUNTAINCAR
from surprise_lib.policies import make_policy
from surprise_lib.rollout import Batch, Sampler, make_vec_env
from surprise_lib.surprise import student_surprise, surprise_weight, teacher_surprise

METHODS = ("ours", "surprise", "trpo", "ppo")
IDENTICAL = {"mountaincar": MOUNTAINCAR, "cartpole": CARTPOLE, "halfcheetah": HALFCHEETAH}
EXPERIMENTS = (*IDENTICAL, *HETEROGENEITY)

# The paper's per-task settings (DESIGN §5): batch, epochs, eta0_T, eta0_S, dynamics width.
PAPER_SETTINGS: dict[str, dict[str, Any]] = {
    MOUNTAINCAR: dict(batch_size=1000, epochs=200, eta0_teacher=0.01, eta0_student=0.05, dyn=64),
    CARTPOLE: dict(batch_size=1000, epochs=200, eta0_teacher=0.005, eta0_student=0.005, dyn=64),
    HALFCHEETAH: dict(
        batch_size=5000, epochs=1000, eta0_teacher=0.001, eta0_student=0.001, dyn=256
    ),
}


def experiment_envs(experiment: str) -> tuple[str, dict[str, Any], dict[str, Any]]:
    """``(env_id, teacher_kwargs, student_kwargs)`` of an experiment name."""
    if experiment in IDENTICAL:
        return IDENTICAL[experiment], {}, {}
    if experiment in HETEROGENEITY:
        teacher, student, env_id = HETEROGENEITY[experiment]
        return env_id, dict(teacher), dict(student)
    raise ValueError(f"experiment must be one of {', '.join(EXPERIMENTS)}; got {experiment!r}")


def _doc(text: str) -> dict[str, str]:
    return {"doc": text}


@dataclass(frozen=True)
class TeachingConfig:
    """Every setting of one run. Fields left at ``None`` take the paper's value
    for the chosen experiment when the config is created (marked "derived")."""

    experiment: str = field(
        default="mountaincar-power",
        metadata=_doc(
            "mountaincar, cartpole, halfcheetah (identical agents) or a HETEROGENEITY name"
        ),
    )
    method: str = field(
        default="ours",
        metadata=_doc(
            "ours (balanced Teacher), surprise (eta0_student = 0), trpo, ppo (no intrinsic reward)"
        ),
    )
    seed: int = field(default=0, metadata=_doc("seeds torch, the environments and the models"))
    epochs: int | None = field(
        default=None, metadata=_doc("training epochs; derived: 200 classic, 1000 HalfCheetah")
    )
    batch_size: int | None = field(
        default=None,
        metadata=_doc(
            "env steps per epoch for each agent; derived: 1000 classic, 5000 HalfCheetah"
        ),
    )
    num_envs: int | None = field(
        default=None,
        metadata=_doc(
            "environment copies stepped together; derived: batch_size / 500 (whole episodes)"
        ),
    )
    eta0_teacher: float | None = field(
        default=None,
        metadata=_doc("eta0_T, weight of the Teacher's surprise; derived from the paper"),
    )
    eta0_student: float | None = field(
        default=None,
        metadata=_doc("eta0_S, weight of the Student's surprise; derived (0 for method surprise)"),
    )
    eta_uses_abs: bool = field(
        default=False,
        metadata=_doc("scale eta by mean |r_e| (authors' code) instead of mean r_e (paper)"),
    )
    kl_samples: int | None = field(
        default=None,
        metadata=_doc(
            "None: exact KL for the Student's surprise; k: k-sample Monte-Carlo estimate"
        ),
    )
    teacher_hidden: tuple[int, ...] = field(
        default=(128, 128), metadata=_doc("Teacher policy MLP (tanh)")
    )
    student_hidden: tuple[int, ...] | None = field(
        default=None,
        metadata=_doc("Student policy MLP; derived: (64, 64) continuous, (128, 128) discrete"),
    )
    value_hidden: tuple[int, ...] = field(default=(128, 128), metadata=_doc("value function MLP"))
    dynamics_hidden: tuple[int, ...] | None = field(
        default=None,
        metadata=_doc("dynamics MLP (ReLU); derived: 3 x 64 classic, 3 x 256 HalfCheetah"),
    )
    gamma: float = field(default=0.99, metadata=_doc("discount factor"))
    gae_lambda: float = field(default=0.98, metadata=_doc("GAE lambda"))
    max_kl: float = field(default=0.01, metadata=_doc("TRPO trust region (mean KL)"))
    cg_iterations: int = field(default=10, metadata=_doc("TRPO conjugate-gradient iterations"))
    backtrack_ratio: float = field(default=0.8, metadata=_doc("TRPO line-search shrink factor"))
    max_backtracks: int = field(default=15, metadata=_doc("TRPO line-search steps"))
    cg_damping: float = field(
        default=1e-5,
        metadata=_doc("added to the Fisher matrix's diagonal (garage 1e-5, sb3-contrib 0.1)"),
    )
    value_lr: float = field(default=2.5e-4, metadata=_doc("value function Adam learning rate"))
    value_epochs: int = field(default=10, metadata=_doc("value function epochs per update"))
    value_minibatch: int = field(default=64, metadata=_doc("value function minibatch size"))
    ppo_lr: float = field(default=2.5e-4, metadata=_doc("PPO Adam learning rate"))
    ppo_clip: float = field(default=0.2, metadata=_doc("PPO clipping range"))
    ppo_epochs: int = field(default=10, metadata=_doc("PPO epochs per update"))
    ppo_minibatch: int = field(default=64, metadata=_doc("PPO minibatch size"))
    bc_lr: float = field(default=1e-3, metadata=_doc("behaviour cloning Adam learning rate"))
    bc_minibatches: int = field(
        default=16, metadata=_doc("behaviour cloning minibatches per epoch")
    )
    bc_epochs: int = field(default=1, metadata=_doc("behaviour cloning passes per Teacher batch"))
    dynamics_lr: float = field(default=1e-4, metadata=_doc("dynamics model Adam learning rate"))
    dynamics_log_var_bounds: tuple[float, float] = field(
        default=(-10.0, 0.5),
        metadata=_doc("soft bounds of the models' log-variance, in standardised target units"),
    )
    dynamics_steps: int = field(default=10, metadata=_doc("dynamics Adam steps per fit"))
    dynamics_batch: int = field(default=256, metadata=_doc("dynamics minibatch size"))
    replay_capacity: int = field(
        default=100_000, metadata=_doc("dynamics replay: latest transitions")
    )
    torch_threads: int = field(
        default=1, metadata=_doc("torch intra-op threads (1 is fastest for these small networks)")
    )

    def __post_init__(self) -> None:
        env_id, _, _ = experiment_envs(self.experiment)
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}; got {self.method!r}")
        paper = PAPER_SETTINGS[env_id]
        discrete = env_id == CARTPOLE
        derived = {
            "epochs": paper["epochs"],
            "batch_size": paper["batch_size"],
            "eta0_teacher": paper["eta0_teacher"] if self.method in ("ours", "surprise") else 0.0,
            "eta0_student": paper["eta0_student"] if self.method == "ours" else 0.0,
            "student_hidden": (128, 128) if discrete else (64, 64),
            "dynamics_hidden": (paper["dyn"],) * 3,
        }
        for name, value in derived.items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        if self.num_envs is None:
            object.__setattr__(self, "num_envs", max(1, self.batch_size // EPISODE_STEPS))
        for name in ("teacher_hidden", "student_hidden", "value_hidden", "dynamics_hidden"):
            value = tuple(getattr(self, name))
            if not value or any(not _is_int(v) or v < 1 for v in value):
                raise ValueError(
                    f"{name} must be a non-empty tuple of positive ints, got {value!r}"
                )
            object.__setattr__(self, name, value)
        self._validate()

    def _validate(self) -> None:
        for name in (
            "epochs", "batch_size", "num_envs", "cg_iterations", "max_backtracks", "value_epochs",
            "value_minibatch", "ppo_epochs", "ppo_minibatch", "bc_minibatches", "bc_epochs",
            "dynamics_steps", "dynamics_batch", "replay_capacity", "torch_threads",
        ):  # fmt: skip
            value = getattr(self, name)
            if not _is_int(value) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if not _is_int(self.seed) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        if self.batch_size % self.num_envs:
            raise ValueError(
                f"batch_size ({self.batch_size}) must be a multiple of num_envs ({self.num_envs})"
            )
        for name in ("eta0_teacher", "eta0_student"):
            value = getattr(self, name)
            if not _is_real(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.method == "surprise" and self.eta0_student != 0:
            raise ValueError(
                f"method 'surprise' has eta0_student = 0 by definition, got {self.eta0_student!r}"
            )
        if self.method in ("trpo", "ppo") and (self.eta0_teacher or self.eta0_student):
            raise ValueError(
                f"method {self.method!r} has no intrinsic reward; leave the eta0s at 0"
            )
        for name, low, high in (
            ("gamma", 0.0, 1.0), ("gae_lambda", 0.0, 1.0), ("backtrack_ratio", 0.0, 1.0),
        ):  # fmt: skip
            value = getattr(self, name)
            if not _is_real(value) or not low < value <= high:
                raise ValueError(f"{name} must be in ({low}, {high}], got {value!r}")
        for name in (
            "max_kl",
            "cg_damping",
            "value_lr",
            "ppo_lr",
            "ppo_clip",
            "bc_lr",
            "dynamics_lr",
        ):
            value = getattr(self, name)
            if not _is_real(value) or value <= 0:
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        bounds = self.dynamics_log_var_bounds
        pair = tuple(bounds) if isinstance(bounds, tuple | list) else ()
        if len(pair) != 2 or not (_is_real(pair[0]) and _is_real(pair[1]) and pair[0] < pair[1]):
            raise ValueError(
                "dynamics_log_var_bounds must be two finite numbers (low, high) with low < high, "
                f"got {self.dynamics_log_var_bounds!r}"
            )
        if self.kl_samples is not None and (not _is_int(self.kl_samples) or self.kl_samples < 1):
            raise ValueError(f"kl_samples must be None or an integer >= 1, got {self.kl_samples!r}")

    @property
    def env_id(self) -> str:
        return experiment_envs(self.experiment)[0]

    @property
    def has_student(self) -> bool:
        return self.method in ("ours", "surprise")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _is_int(value: Any) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def _is_real(value: Any) -> bool:
    return (
        isinstance(value, int | float | np.number)
        and not isinstance(value, bool)
        and math.isfinite(value)
    )


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else float("nan")


def _dynamics(cfg: TeachingConfig, obs_space: spaces.Box, act_space: spaces.Space, seed: int):
    discrete = isinstance(act_space, spaces.Discrete)
    act_dim = int(act_space.n) if discrete else act_space.shape[0]
    return GaussianDynamics(
        obs_space.shape[0],
        act_dim,
        cfg.dynamics_hidden,
        discrete_actions=discrete,
        log_var_bounds=tuple(cfg.dynamics_log_var_bounds),
        lr=cfg.dynamics_lr,
        steps_per_fit=cfg.dynamics_steps,
        batch_size=cfg.dynamics_batch,
        replay_capacity=cfg.replay_capacity,
        seed=seed,
    )


def _fit_inputs(batch: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    return batch.flat("obs"), batch.flat("env_act"), batch.flat("next_obs")


COLUMNS = [
    "epoch", "env_steps", "student_env_steps", "wall_time_s", "teacher_return",
    "student_return", "teacher_surprise", "student_surprise", "eta_teacher", "eta_student",
    "success_rate", "student_success_rate", "intrinsic_reward", "bc_loss", "policy_kl",
    "value_loss", "teacher_episodes",
]  # fmt: skip


class TeachingLoop:
    """The state of one run, advanced one epoch at a time by :meth:`epoch`.

    :func:`run` is a loop over this; chapters use it directly to look at the
    agents between epochs. Attributes: ``teacher`` (a
    :class:`~surprise_lib.agent.PolicyLearner`), ``student`` (the Student's
    policy, or None), ``teacher_model`` and ``student_model`` (the dynamics
    models, or None), ``last_batch`` and ``last_student_batch`` (the latest
    :class:`~surprise_lib.rollout.Batch` of each), ``rows`` (the history so far).

    Set torch's thread count yourself when using the class directly
    (:func:`run` sets ``cfg.torch_threads``).
    """

    def __init__(self, cfg: TeachingConfig) -> None:
        if not isinstance(cfg, TeachingConfig):
            raise TypeError(f"cfg must be a TeachingConfig, got {type(cfg).__name__}")
        self.cfg = cfg
        self._start = time.perf_counter()
        torch.manual_seed(cfg.seed)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        env_id, teacher_kwargs, student_kwargs = experiment_envs(cfg.experiment)
        self.steps_per_env = cfg.batch_size // cfg.num_envs

        teacher_envs = make_vec_env(env_id, cfg.num_envs, **teacher_kwargs)
        obs_space = teacher_envs.single_observation_space
        act_space = teacher_envs.single_action_space
        self.teacher_sampler = Sampler(teacher_envs, seed=cfg.seed * 1000)
        self.teacher = PolicyLearner(
            obs_space,
            act_space,
            algorithm="ppo" if cfg.method == "ppo" else "trpo",
            policy_hidden=cfg.teacher_hidden,
            value_hidden=cfg.value_hidden,
            gamma=cfg.gamma,
            gae_lambda=cfg.gae_lambda,
            max_kl=cfg.max_kl,
            cg_iterations=cfg.cg_iterations,
            backtrack_ratio=cfg.backtrack_ratio,
            max_backtracks=cfg.max_backtracks,
            damping=cfg.cg_damping,
            value_lr=cfg.value_lr,
            value_epochs=cfg.value_epochs,
            value_minibatch=cfg.value_minibatch,
            ppo_lr=cfg.ppo_lr,
            ppo_clip=cfg.ppo_clip,
            ppo_epochs=cfg.ppo_epochs,
            ppo_minibatch=cfg.ppo_minibatch,
            generator=self.generator,
        )
        self.teacher_model = self.student_model = self.student = None
        self.student_sampler = self.bc_optimizer = None
        self.last_batch = self.last_student_batch = None
        if cfg.has_student:
            self.teacher_model = _dynamics(cfg, obs_space, act_space, seed=cfg.seed * 1000 + 1)
            self.student_model = _dynamics(cfg, obs_space, act_space, seed=cfg.seed * 1000 + 2)
            student_envs = make_vec_env(env_id, cfg.num_envs, **student_kwargs)
            if (
                student_envs.single_observation_space != obs_space
                or student_envs.single_action_space != act_space
            ):
                raise ValueError(
                    f"Teacher and Student spaces differ in {cfg.experiment!r}: "
                    f"{obs_space}/{act_space} vs "
                    f"{student_envs.single_observation_space}/{student_envs.single_action_space}"
                )
            self.student_sampler = Sampler(student_envs, seed=cfg.seed * 1000 + 500)
            self.student = make_policy(obs_space, act_space, cfg.student_hidden)
            self.bc_optimizer = torch.optim.Adam(
                self.student.parameters(), lr=cfg.bc_lr, fused=True
            )
        self.eta_student = cfg.eta0_student
        self.student_fitted = False
        self.rows: list[dict[str, float]] = []

    def epoch(self) -> dict[str, float]:
        """Run one epoch of the algorithm; returns (and records) its row."""
        cfg, nan = self.cfg, float("nan")
        batch = self.teacher_sampler.collect(self.teacher.policy, self.steps_per_env)
        self.last_batch = batch
        row: dict[str, float] = {
            "epoch": len(self.rows),
            "env_steps": self.teacher_sampler.total_steps,
            "teacher_return": _mean(batch.episode_returns),
            "success_rate": _mean([float(s) for s in batch.episode_success]),
            "teacher_episodes": len(batch.episode_returns),
        }
        intrinsic = None
        if cfg.has_student:
            obs, act, next_obs = _fit_inputs(batch)
            self.teacher_model.fit(obs, act, next_obs)
            eta_teacher = surprise_weight(cfg.eta0_teacher, batch.reward, absolute=cfg.eta_uses_abs)
            with torch.no_grad():
                surprise_t = teacher_surprise(self.teacher_model, obs, act, next_obs)
                # Before the Student's model has seen any data its KL is noise: leave it out.
                surprise_s = (
                    student_surprise(
                        self.teacher_model, self.student_model, obs, act, n_samples=cfg.kl_samples
                    )
                    if self.student_fitted
                    else torch.zeros_like(surprise_t)
                )
            intrinsic = eta_teacher * surprise_t - self.eta_student * surprise_s
            intrinsic = intrinsic.reshape(batch.reward.shape)
            row.update(
                teacher_surprise=surprise_t.mean().item(),
                student_surprise=surprise_s.mean().item() if self.student_fitted else nan,
                eta_teacher=eta_teacher,
                eta_student=self.eta_student,
                intrinsic_reward=intrinsic.mean().item(),
            )
        stats = self.teacher.update(batch, intrinsic)
        row["policy_kl"] = stats.get("policy_kl", nan)
        row["value_loss"] = stats["value_loss"]

        if cfg.has_student:
            losses = behaviour_clone(
                self.student,
                self.bc_optimizer,
                batch.flat("obs"),
                batch.flat("act"),
                minibatches=cfg.bc_minibatches,
                epochs=cfg.bc_epochs,
                generator=self.generator,
            )
            student_batch = self.student_sampler.collect(self.student, self.steps_per_env)
            self.last_student_batch = student_batch
            self.student_model.fit(*_fit_inputs(student_batch))
            self.student_fitted = True
            self.eta_student = surprise_weight(
                cfg.eta0_student, student_batch.reward, absolute=cfg.eta_uses_abs
            )
            row.update(
                bc_loss=losses[-1],
                student_return=_mean(student_batch.episode_returns),
                student_success_rate=_mean([float(s) for s in student_batch.episode_success]),
                student_env_steps=self.student_sampler.total_steps,
            )
        row["wall_time_s"] = time.perf_counter() - self._start
        self.rows.append(row)
        return row

    def history(self) -> pd.DataFrame:
        """The rows so far as a table with the columns of :func:`run`."""
        return pd.DataFrame(self.rows).reindex(columns=COLUMNS)


def run(cfg: TeachingConfig, progress: bool = True) -> pd.DataFrame:
    """Train for ``cfg.epochs`` epochs; one row of the returned table per epoch.

    Columns: ``epoch``, ``env_steps`` (the Teacher's, cumulative),
    ``student_env_steps``, ``wall_time_s`` (cumulative), ``teacher_return``
    and ``student_return`` (mean undiscounted extrinsic return of the episodes
    each ended that epoch, each in its own environment), ``teacher_surprise``
    (mean -log P_T over the Teacher's batch), ``student_surprise`` (mean KL
    from the Teacher's model to the Student's over the Teacher's batch),
    ``eta_teacher``, ``eta_student``, ``success_rate`` (share of the Teacher's
    episodes that earned any reward), ``student_success_rate``,
    ``intrinsic_reward``, ``bc_loss``, ``policy_kl``, ``value_loss``,
    ``teacher_episodes``. Columns that a method does not have are NaN.

    ``progress`` shows a tqdm bar (notebook or terminal, detected).
    """
    if not isinstance(cfg, TeachingConfig):
        raise TypeError(f"cfg must be a TeachingConfig, got {type(cfg).__name__}")
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(cfg.torch_threads)
    try:
        loop = TeachingLoop(cfg)
        desc = f"{cfg.experiment}/{cfg.method}/seed {cfg.seed}"
        with tqdm(total=cfg.epochs, desc=desc, disable=not progress, leave=False) as bar:
            for _ in range(cfg.epochs):
                row = loop.epoch()
                bar.update()
                bar.set_postfix(
                    T=f"{row['teacher_return']:.1f}",
                    S=f"{row.get('student_return', float('nan')):.1f}",
                )
        return loop.history()
    finally:
        torch.set_num_threads(previous_threads)
