"""The two surprises of the paper, their weights, and the Teacher's shaped reward.

- Teacher surprise: how unlikely the Teacher's own model found what actually
  happened, ``-log P_phiT(s' | s, a)``. It is the cross-entropy between the
  true transition law and the model; the true law's entropy, the other half of
  the KL divergence, is dropped because in a deterministic environment it is
  the same at every state-action pair.
- Student surprise: how far the Student's model is from the Teacher's at the
  same state-action pair, ``KL(P_phiT(. | s, a) || P_phiS(. | s, a))``. Both
  models are diagonal Gaussians, so the KL has a closed form; the authors'
  code estimates it from one sample instead, available here as ``n_samples``.
- The weights ``eta = eta0 / max(1, mean extrinsic reward per step)`` shrink
  the intrinsic reward once the task reward starts to flow.

All functions take a batch of N transitions and return (N,) tensors with no
gradient attached: they are rewards, not losses.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
import torch
from torch.distributions import Independent, kl_divergence

from surprise_lib.core import checks
from surprise_lib.learning import transitions
from surprise_lib.learning.dynamics import GaussianDynamics

__all__ = [
    "ShapedReward",
    "shaped_reward",
    "student_surprise",
    "surprise_weight",
    "teacher_surprise",
]


def teacher_surprise(teacher: GaussianDynamics, obs: Any, act: Any, next_obs: Any) -> torch.Tensor:
    """``-log P_phiT(next_obs | obs, act)`` for each transition, in nats, shape (N,).

    ``obs``/``next_obs`` are (N, obs_dim) and ``act`` as the model expects.
    """
    with torch.no_grad():
        return teacher.nll(obs, act, next_obs)


def student_surprise(
    teacher: GaussianDynamics,
    student: GaussianDynamics,
    obs: Any,
    act: Any,
    n_samples: int | None = None,
) -> torch.Tensor:
    """``KL(P_phiT(. | obs, act) || P_phiS(. | obs, act))`` for each pair, in nats, shape (N,).

    Args:
        teacher, student: models over the same observation and action spaces.
        obs, act: (N, obs_dim) observations and the actions taken there.
        n_samples: ``None`` (default) gives the exact closed-form KL of the two
            diagonal Gaussians. An integer k >= 1 gives instead the Monte-Carlo
            estimate ``mean_k [log P_T(x_k) - log P_S(x_k)]`` with ``x_k ~ P_T``
            drawn from torch's global generator; k = 1 is the authors' estimator.
            It is unbiased but noisy and can be negative.

    Raises:
        ValueError: if the two models describe different spaces, or ``n_samples``
            is not a positive integer.
    """
    _check_same_spaces(teacher, student)
    _check_n_samples(n_samples)
    with torch.no_grad():
        return _kl(teacher(obs, act), student(obs, act), n_samples)


def _check_n_samples(n_samples: int | None) -> None:
    if n_samples is not None and not (checks.is_integer(n_samples) and n_samples >= 1):
        raise ValueError(f"n_samples must be None (exact KL) or an integer >= 1, got {n_samples!r}")


def _kl(
    p_teacher: Independent,
    p_student: Independent,
    n_samples: int | None,
    generators: Sequence[torch.Generator] | None = None,
) -> torch.Tensor:
    """The exact KL of two diagonal Gaussians, or its k-sample estimate.

    For models of M stacked members (batch shape (M, N)), ``generators`` gives
    each member its own stream for the k samples, so that a member's estimate
    never depends on its batch-mates."""
    if n_samples is None:
        return kl_divergence(p_teacher, p_student)
    if generators is None:
        x = p_teacher.sample((int(n_samples),))  # (k, N, obs_dim)
    else:
        mean, std = p_teacher.base_dist.loc, p_teacher.base_dist.scale
        shape = (int(n_samples), *mean.shape[1:])
        noise = torch.stack([torch.randn(shape, generator=g) for g in generators], dim=1)
        x = mean + std * noise  # (k, M, N, obs_dim)
    return (p_teacher.log_prob(x) - p_student.log_prob(x)).mean(dim=0)


def surprise_weight(eta0: float, extrinsic_rewards: Any, *, absolute: bool = False) -> float:
    """``eta0 / max(1, mean(extrinsic_rewards))``, the weight of a surprise term.

    Args:
        eta0: the base weight, a finite number >= 0 (the paper's eta_0).
        extrinsic_rewards: the per-step extrinsic rewards of one batch (any
            shape, at least one value).
        absolute: average ``|r|`` instead of ``r``, as the authors' code does.
            The paper's tasks have rewards >= 0, where the two agree.

    Raises:
        ValueError: for a negative or non-finite ``eta0``, or rewards that are
            empty or not finite.
    """
    eta0 = checks.non_negative("eta0", eta0)
    r = np.asarray(
        extrinsic_rewards.detach().cpu()
        if torch.is_tensor(extrinsic_rewards)
        else extrinsic_rewards,
        dtype=np.float64,
    )
    if r.size == 0:
        raise ValueError("extrinsic_rewards is empty; eta needs at least one reward")
    if not np.isfinite(r).all():
        raise ValueError("extrinsic_rewards contains NaN or inf")
    mean = float(np.abs(r).mean() if absolute else r.mean())
    return eta0 / max(1.0, mean)


class ShapedReward(NamedTuple):
    """The Teacher's reward and its parts, each (N,) (or (M, N) for M stacked
    members) with no gradient."""

    reward: torch.Tensor
    """``r_e + eta_T * teacher_surprise - eta_S * student_surprise``"""
    extrinsic: torch.Tensor
    """``r_e``, the environment's reward"""
    teacher_surprise: torch.Tensor
    """``-log P_phiT(s' | s, a)``"""
    student_surprise: torch.Tensor | None
    """``KL(P_phiT || P_phiS)``, or None when there is no Student model"""

    @property
    def intrinsic(self) -> torch.Tensor:
        """The intrinsic part ``eta_T * teacher_surprise - eta_S * student_surprise``."""
        return self.reward - self.extrinsic


def shaped_reward(
    teacher: Any,
    student: Any | None,
    obs: Any,
    act: Any,
    next_obs: Any,
    extrinsic_rewards: Any,
    *,
    eta_teacher: float | Sequence[float],
    eta_student: float | Sequence[float],
    n_samples: int | None = None,
    generators: Sequence[torch.Generator] | None = None,
) -> ShapedReward:
    """The Teacher's reward ``r_e + eta_T * teacher surprise - eta_S * student surprise``.

    The paper's equation, for one run or for M runs at once:

    - one run: ``teacher`` and ``student`` are
      :class:`~surprise_lib.learning.dynamics.GaussianDynamics`, the batch is N
      transitions (``obs`` (N, obs_dim), ``extrinsic_rewards`` (N,)) and each
      weight is a number;
    - M stacked runs (the engine, :mod:`surprise_lib.engine.loop`): the models are
      :class:`~surprise_lib.learning.stacked_dynamics.StackedDynamics`, every input has a
      leading member axis (``obs`` (M, N, obs_dim), ``extrinsic_rewards``
      (M, N)) and each weight is a sequence of M numbers.

    Args:
        teacher, student: the two dynamics models. ``student`` may be ``None``
            when ``eta_student`` is 0: the surprise-maximisation baseline, or
            the first epoch, before the Student's model has seen any data.
        obs, act, next_obs, extrinsic_rewards: the Teacher's transitions.
        eta_teacher, eta_student: the weights, usually from :func:`surprise_weight`.
        n_samples: passed to :func:`student_surprise` (``None``: exact KL).
        generators: one per stacked member, for the samples of ``n_samples``.

    Returns a :class:`ShapedReward`: ``.reward`` and the two surprises.

    Raises:
        ValueError: for negative weights, rewards of the wrong shape, a missing
            Student with a non-zero weight, or models over different spaces.
    """
    stacked = not isinstance(teacher, GaussianDynamics)
    eta_t = _weights("eta_teacher", eta_teacher, stacked)
    eta_s = _weights("eta_student", eta_student, stacked)
    if student is None and bool(torch.as_tensor(eta_s).ne(0).any()):
        raise ValueError("student is None but eta_student is not 0; pass the Student's model")
    if student is not None:
        _check_same_spaces(teacher, student)
        _check_n_samples(n_samples)
    with torch.no_grad():
        # One forward pass of the Teacher's model serves both surprises.
        p_teacher = teacher(obs, act)
        surprise_t = -p_teacher.log_prob(_next_observations(teacher, next_obs, p_teacher))
        r_e = _extrinsic(extrinsic_rewards, surprise_t.shape)
        reward = r_e + eta_t * surprise_t
        surprise_s = None
        if student is not None:
            surprise_s = _kl(p_teacher, student(obs, act), n_samples, generators)
            reward = reward - eta_s * surprise_s
    return ShapedReward(reward, r_e, surprise_t, surprise_s)


def _extrinsic(rewards: Any, shape: torch.Size) -> torch.Tensor:
    """The environment's rewards as a float32 tensor of the surprises' ``shape``."""
    r_e = torch.as_tensor(
        np.asarray(rewards) if not torch.is_tensor(rewards) else rewards, dtype=torch.float32
    )
    if r_e.shape != shape:
        raise ValueError(
            f"extrinsic_rewards must have shape {tuple(shape)}, got {tuple(r_e.shape)}"
        )
    if not torch.isfinite(r_e).all():
        raise ValueError("extrinsic_rewards contains NaN or inf")
    return r_e


def _weights(name: str, value: Any, stacked: bool) -> float | torch.Tensor:
    """A weight as one number (one run) or as an (M, 1) column (M stacked runs)."""
    if not stacked:
        return checks.non_negative(name, value)
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise ValueError(f"{name} must hold one weight per stacked member, got {value!r}")
    values = [checks.non_negative(f"{name}[{i}]", v) for i, v in enumerate(value)]
    return torch.tensor(values).unsqueeze(1)


def _next_observations(teacher: Any, next_obs: Any, p_teacher: Independent) -> torch.Tensor:
    """``next_obs`` checked against the batch the Teacher's model predicted."""
    if isinstance(teacher, GaussianDynamics):
        return transitions.observations(
            "next_obs", next_obs, teacher.obs_dim, p_teacher.batch_shape[0]
        )
    t = transitions.as_float_tensor("next_obs", next_obs)
    expected = (*p_teacher.batch_shape, teacher.obs_dim)
    if tuple(t.shape) != expected:
        raise ValueError(f"next_obs must have shape {expected}, got {tuple(t.shape)}")
    transitions.check_finite("next_obs", t)
    return t


def _check_same_spaces(teacher: GaussianDynamics, student: GaussianDynamics) -> None:
    """Surprise compares two models at the same (s, a): their spaces must match."""
    t = (teacher.obs_dim, teacher.act_dim, teacher.discrete_actions)
    s = (student.obs_dim, student.act_dim, student.discrete_actions)
    if t != s:
        raise ValueError(
            "Teacher and Student models must share observation and action spaces: "
            f"Teacher has obs_dim={t[0]}, act_dim={t[1]}, discrete_actions={t[2]}; "
            f"Student has obs_dim={s[0]}, act_dim={s[1]}, discrete_actions={s[2]}"
        )
