"""Behaviour cloning: the Student imitates the Teacher's demonstrations.

The Student never sees a reward. It maximises the likelihood of the
Teacher's actions in the Teacher's states, ``mean log pi_S(a_T | s_T)``, by
minibatch Adam (the authors' code: lr 1e-3, 16 minibatches per epoch). A
Gaussian Student learns both a mean and a spread; a categorical one the
Teacher's action frequencies. :func:`clone_students` clones M stacked
Students at once (:mod:`surprise_lib.learning.values` on the layout).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from surprise_lib.core import checks
from surprise_lib.core.settings import Settings, setting
from surprise_lib.learning.stacked import StackedPolicy
from surprise_lib.learning.values import member_minibatches


@dataclass(frozen=True)
class CloneSettings(Settings):
    """The Student's policy and how it clones the Teacher."""

    policy_hidden: tuple[int, ...] | None = setting(None, checks.widths)
    """Student policy MLP (tanh); derived: (64, 64) continuous, (128, 128) discrete actions"""
    lr: float = setting(1e-3, checks.positive)
    """Adam learning rate of behaviour cloning; 1e-3 (typical 1e-4 to 1e-2)"""
    minibatches_per_epoch: int = setting(16, checks.integer)
    """minibatches per pass over the demonstrations (a count, not a size); 16"""
    passes: int = setting(1, checks.integer)
    """passes over each Teacher batch; 1 (typical 1-10)"""


def imitation_loss(policy: torch.nn.Module, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
    """``-mean log pi(act | obs)``, the negative log-likelihood of the demonstrations:
    of one policy's (N, ...) (a number), or of each of M stacked policies' (M, N, ...)."""
    return -policy(obs).log_prob(act).mean(dim=-1)


def clone_students(
    policy: StackedPolicy,
    optimizer: torch.optim.Optimizer,
    obs: torch.Tensor,
    act: torch.Tensor,
    settings: CloneSettings,
    generators: Sequence[torch.Generator],
) -> torch.Tensor:
    """Behaviour cloning of every member on its own demonstrations (M, N, ...);
    the loss ``-mean log pi(act | obs)`` of every step, (M, steps)."""
    s = settings
    n = obs.shape[1]
    if n == 0:
        raise ValueError("behaviour cloning needs at least one demonstration, got 0")
    size = max(1, math.ceil(n / s.minibatches_per_epoch))
    losses = []
    for _ in range(s.passes):
        for o, a in member_minibatches(obs, act, size=size, generators=generators):
            loss = imitation_loss(policy, o, a)
            optimizer.zero_grad(set_to_none=True)
            loss.sum().backward()
            optimizer.step()
            losses.append(loss.detach())
    return torch.stack(losses, dim=1)
