"""Behaviour cloning: the Student imitates the Teacher's demonstrations.

The Student never sees a reward. It maximises the likelihood of the
Teacher's actions in the Teacher's states, ``mean log pi_S(a_T | s_T)``, by
minibatch Adam (the authors' code: lr 1e-3, 16 minibatches per epoch). A
Gaussian Student learns both a mean and a spread; a categorical one the
Teacher's action frequencies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from surprise_lib import checks
from surprise_lib.learning import minibatches
from surprise_lib.settings import Settings, setting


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
    """``-mean log pi(act | obs)``, the negative log-likelihood of the demonstrations."""
    return -policy(obs).log_prob(act).mean()


def behaviour_clone(
    policy: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    obs: torch.Tensor,
    act: torch.Tensor,
    settings: CloneSettings | None = None,
    generator: torch.Generator | None = None,
) -> list[float]:
    """Fit ``policy`` to demonstrations (obs (N, obs_dim), act (N, ...)) in place.

    Each of ``settings.passes`` passes is split into
    ``settings.minibatches_per_epoch`` shuffled minibatches, one Adam step
    each (the learning rate is the optimiser's). Returns the loss of every step.
    """
    s = settings or CloneSettings()
    n = obs.shape[0]
    if n == 0:
        raise ValueError("behaviour cloning needs at least one demonstration, got 0")
    if act.shape[0] != n:
        raise ValueError(f"obs has {n} rows but act has {act.shape[0]}")
    size = max(1, math.ceil(n / s.minibatches_per_epoch))
    losses = []
    for _ in range(s.passes):
        for o, a in minibatches(obs, act, size=size, generator=generator):
            loss = imitation_loss(policy, o, a)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
    return losses
