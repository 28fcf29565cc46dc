"""The configuration of one run: :class:`TeachingConfig` and the paper's per-task values.

Re-exported by :mod:`surprise_lib.engine.teaching`; the command line and the
runner's ``config.json`` are generated from this class and its nested
settings (see :mod:`surprise_lib.core.settings`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace
from typing import Any, Literal, NamedTuple

import gymnasium as gym
from gymnasium import spaces

from surprise_lib.core import checks
from surprise_lib.core.settings import Settings, setting
from surprise_lib.engine.learners import LearnerSettings
from surprise_lib.envs import CARTPOLE, EPISODE_STEPS, EXPERIMENTS, HALFCHEETAH, MOUNTAINCAR
from surprise_lib.learning.bc import CloneSettings
from surprise_lib.learning.dynamics import DynamicsSettings

__all__ = ["METHODS", "PAPER_SETTINGS", "PaperSettings", "TeachingConfig"]

METHODS = ("ours", "surprise", "trpo", "ppo")
Method = Literal["ours", "surprise", "trpo", "ppo"]


class PaperSettings(NamedTuple):
    """The per-task values of the paper's experiments (DESIGN §5).

    The paper states none of them except, for HalfCheetah, eta0_T = eta0_S =
    0.001 (its Fig. 4, which adds eta0_S = 0.005); batch sizes, epochs, the
    other weights and the model widths are those of the authors' configuration
    files.
    """

    batch_size: int
    epochs: int
    eta0_teacher: float
    eta0_student: float
    dynamics_width: int


PAPER_SETTINGS = {
    MOUNTAINCAR: PaperSettings(1000, 200, 0.01, 0.05, 64),
    CARTPOLE: PaperSettings(1000, 200, 0.005, 0.005, 64),
    HALFCHEETAH: PaperSettings(5000, 1000, 0.001, 0.001, 256),
}

EnvKwargs = dict[str, bool | float | None]  # bool first: True is not 1.0
# The choices of the command line's --experiment, from the one table.
Experiment = Literal[tuple(EXPERIMENTS)]


def _experiment(name: str, value: str) -> str:
    return checks.one_of(name, value, EXPERIMENTS)


@functools.cache
def _probe_env(env_id: str, kwargs: tuple[tuple[str, Any], ...]) -> spaces.Space:
    """Build one environment (its own checks validate the keyword arguments)
    and return its action space."""
    env = gym.make(env_id, **dict(kwargs))
    try:
        return env.action_space
    finally:
        env.close()


@dataclass(frozen=True)
class TeachingConfig(Settings):
    """Every setting of one run. Fields left at ``None`` take the value of the
    paper's experiment (:data:`PAPER_SETTINGS`: the authors' code where the paper
    is silent) when the config is created (marked "derived")."""

    experiment: Experiment = setting("mountaincar-power", _experiment)
    """mountaincar, cartpole, halfcheetah (identical agents) or a HETEROGENEITY name"""
    method: Method = "ours"
    """ours (balanced Teacher), surprise (eta0_student = 0), trpo or ppo (no intrinsic reward)"""
    seed: int = setting(0, checks.non_negative_integer)
    """root of every random stream of the run (see surprise_lib.core.seeding)"""
    epochs: int | None = setting(None, checks.integer)
    """training epochs; derived: 200 classic control, 1000 HalfCheetah"""
    batch_size: int | None = setting(None, checks.integer)
    """env steps per epoch for each agent; derived: 1000 classic control, 5000 HalfCheetah"""
    num_envs: int | None = setting(None, checks.integer)
    """environment copies stepped together; derived: batch_size / 500 (whole episodes)"""
    eta0_teacher: float | None = setting(None, checks.non_negative)
    """eta0_T, weight of the Teacher's surprise; derived from PAPER_SETTINGS (0 for trpo, ppo)"""
    eta0_student: float | None = setting(None, checks.non_negative)
    """eta0_S, weight of the Student's surprise; derived from PAPER_SETTINGS (0 unless ours)"""
    eta_uses_abs: bool = False
    """scale eta by the mean |r_e| (authors' code) instead of the mean r_e (paper)"""
    kl_samples: int | None = setting(None, checks.integer)
    """None: exact KL for the Student's surprise; k: a k-sample Monte-Carlo estimate"""
    teacher_env_kwargs: EnvKwargs | None = None
    """the Teacher's environment keyword arguments; None: the experiment's"""
    student_env_kwargs: EnvKwargs | None = None
    """the Student's environment keyword arguments; None: the experiment's"""
    teacher: LearnerSettings = setting(LearnerSettings)
    """the Teacher's policy, TRPO/PPO step and value function"""
    student: CloneSettings = setting(CloneSettings)
    """the Student's policy and behaviour cloning"""
    dynamics: DynamicsSettings = setting(DynamicsSettings)
    """both agents' dynamics models (default: the authors' regressor)"""

    def _derive(self) -> None:
        if self.experiment not in EXPERIMENTS:  # named before anything reads it
            _experiment("experiment", self.experiment)
        pair = EXPERIMENTS[self.experiment]
        paper = PAPER_SETTINGS[pair.env_id]
        intrinsic = self.method in ("ours", "surprise")
        derived = {
            "epochs": paper.epochs,
            "batch_size": paper.batch_size,
            "eta0_teacher": paper.eta0_teacher if intrinsic else 0.0,
            "eta0_student": paper.eta0_student if self.method == "ours" else 0.0,
            "teacher_env_kwargs": dict(pair.teacher_kwargs),
            "student_env_kwargs": dict(pair.student_kwargs),
        }
        for name, value in derived.items():
            if getattr(self, name) is None:
                self._set(name, value)
        if self.num_envs is None:
            self._set("num_envs", max(1, self.batch_size // EPISODE_STEPS))
        if self.dynamics.hidden_sizes is None:
            width = (paper.dynamics_width,) * 3
            self._set("dynamics", replace(self.dynamics, hidden_sizes=width))
        if self.student.policy_hidden is None:
            hidden = (128, 128) if self.discrete_actions else (64, 64)
            self._set("student", replace(self.student, policy_hidden=hidden))

    def _check(self) -> None:
        if self.batch_size % self.num_envs:
            raise ValueError(
                f"batch_size ({self.batch_size}) must be a multiple of num_envs ({self.num_envs})"
            )
        if self.method == "surprise" and self.eta0_student != 0:
            raise ValueError(
                f"method 'surprise' has eta0_student = 0 by definition, got {self.eta0_student!r}"
            )
        if self.method in ("trpo", "ppo") and (self.eta0_teacher or self.eta0_student):
            raise ValueError(
                f"method {self.method!r} has no intrinsic reward; leave the eta0s at 0"
            )
        teacher = self._action_space(self.teacher_env_kwargs, "teacher_env_kwargs")
        student = self._action_space(self.student_env_kwargs, "student_env_kwargs")
        if teacher != student:
            raise ValueError(
                f"Teacher and Student action spaces differ in {self.experiment!r}: "
                f"{teacher} vs {student}"
            )

    def _action_space(self, kwargs: EnvKwargs, name: str) -> spaces.Space:
        try:
            return _probe_env(self.env_id, tuple(sorted(kwargs.items())))
        except (ValueError, TypeError) as err:
            raise ValueError(f"{name} {kwargs!r} rejected by {self.env_id}: {err}") from None

    @property
    def env_id(self) -> str:
        return EXPERIMENTS[self.experiment].env_id

    @property
    def discrete_actions(self) -> bool:
        """From the environment's action space (not from its name)."""
        return isinstance(_probe_env(self.env_id, ()), spaces.Discrete)

    @property
    def has_student(self) -> bool:
        return self.method in ("ours", "surprise")
