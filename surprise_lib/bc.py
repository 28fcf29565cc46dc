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

import numpy as np
import torch

from surprise_lib import checks, fastmlp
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
    fast: bool = False
    """explicit-gradient steps of surprise_lib.fastmlp: same mathematics, other float rounding"""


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

    This library's policies trained by ``torch.optim.Adam`` take their steps in
    :mod:`surprise_lib.fastmlp` (the same mathematics without autograd's
    per-step overhead); any other module or optimizer goes through autograd.
    """
    s = settings or CloneSettings()
    n = obs.shape[0]
    if n == 0:
        raise ValueError("behaviour cloning needs at least one demonstration, got 0")
    if act.shape[0] != n:
        raise ValueError(f"obs has {n} rows but act has {act.shape[0]}")
    size = max(1, math.ceil(n / s.minibatches_per_epoch))
    net = fastmlp.network(policy, min(size, n), optimizer, (obs, act)) if s.fast else None
    head = fastmlp.policy_head(policy, net, act) if net is not None else None
    if head is None:
        return _behaviour_clone_autograd(policy, optimizer, obs, act, s, size, generator)
    losses = []
    with net:
        for _ in range(s.passes):
            for o, a in minibatches(obs, act, size=size, generator=generator):
                log_p = head.log_prob(net.forward(o), a.numpy())
                losses.append(-float(log_p.mean()))
                net.backward(head.backward(np.full(len(o), -1 / len(o), np.float32)))
                net.step()
    return losses


def _behaviour_clone_autograd(
    policy: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    obs: torch.Tensor,
    act: torch.Tensor,
    s: CloneSettings,
    size: int,
    generator: torch.Generator | None,
) -> list[float]:
    """:func:`behaviour_clone` through autograd and ``optimizer.step()``."""
    losses = []
    for _ in range(s.passes):
        for o, a in minibatches(obs, act, size=size, generator=generator):
            loss = imitation_loss(policy, o, a)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
    return losses
