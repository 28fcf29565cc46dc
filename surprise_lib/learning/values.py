"""What every learner shares: advantages, shuffled minibatches, the value fit.

- :func:`gae`, generalised advantage estimation on time-major batches, and
  :func:`centre`, garage's advantage normalisation;
- :func:`member_minibatches`, one shuffled pass over each of M members' data
  (the value fit, PPO and behaviour cloning all draw their rows with it);
- :class:`ValueSettings` and :func:`fit_values`, the regression of V(s) on
  the GAE returns by minibatch Adam.

The learners' updates are written for M stacked members at once (the
engine's layout, :mod:`surprise_lib.learning.stacked`): member m's data is row m of
every (M, N, ...) tensor, with one random generator per member, and a run
alone is M = 1. Gradients come from one backward pass of the members'
summed losses: the sum's derivative with respect to each member's loss is
exactly one, so each member receives its own gradient.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from surprise_lib.core import checks
from surprise_lib.core.settings import Settings, setting
from surprise_lib.learning.jacobian import LinearisedMLP
from surprise_lib.learning.stacked import StackedValue, take_rows


def gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    next_values: torch.Tensor,
    terminated: torch.Tensor,
    done: torch.Tensor,
    gamma: float,
    gae_lambda: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation on time-major (T, N) tensors.

    ``delta_t = r_t + gamma * V(s_{t+1}) * (1 - terminated_t) - V(s_t)`` and
    ``A_t = delta_t + gamma * gae_lambda * (1 - done_t) * A_{t+1}``. A terminated step
    has no future value; a truncated one (time limit, or the batch's last
    step) keeps ``V(s_{t+1})`` as its bootstrap but does not pass advantage
    back across the episode boundary.

    Returns ``(advantages, returns)`` with ``returns = advantages + values``,
    the value function's regression targets.
    """
    not_terminal = (~terminated).to(rewards.dtype)
    deltas = rewards + gamma * next_values * not_terminal - values
    # The backward recursion runs in numpy: per step it touches only N numbers,
    # where torch's per-call overhead would dominate.
    deltas_np = deltas.detach().numpy()
    carry = gamma * gae_lambda * (~done).numpy()
    advantages = np.empty_like(deltas_np)
    running = np.zeros_like(deltas_np[0])
    for t in range(len(deltas_np) - 1, -1, -1):
        running = deltas_np[t] + carry[t] * running
        advantages[t] = running
    advantages = torch.from_numpy(advantages)
    return advantages, advantages + values


def centre(advantages: torch.Tensor) -> torch.Tensor:
    """Advantages rescaled to mean 0 and standard deviation 1 (garage's
    ``center_adv``): a run's (N,), or each member's row of (M, N)."""
    mean = advantages.mean(dim=-1, keepdim=True)
    return (advantages - mean) / (advantages.std(dim=-1, keepdim=True) + 1e-8)


def member_minibatches(
    *tensors: torch.Tensor, size: int, generators: Sequence[torch.Generator]
) -> Iterator[tuple[torch.Tensor, ...]]:
    """One shuffled pass over (M, N, ...) tensors, ``size`` rows of every member
    at a time; member m's order is drawn from ``generators[m]`` as
    ``torch.randperm(N, generator=generators[m])``."""
    n = tensors[0].shape[1]
    order = torch.stack([torch.randperm(n, generator=g) for g in generators])
    yield from zip(*(take_rows(t, order).split(size, dim=1) for t in tensors), strict=True)


@dataclass(frozen=True)
class ValueSettings(Settings):
    """The value function V(s) and its regression on the GAE returns."""

    hidden_sizes: tuple[int, ...] = setting((128, 128), checks.widths)
    """hidden tanh layers of the value MLP; garage's (128, 128)"""
    lr: float = setting(2.5e-4, checks.positive)
    """Adam learning rate of the value fit; 2.5e-4 (typical 1e-4 to 1e-3)"""
    passes: int = setting(10, checks.integer)
    """passes over the batch per value fit; 10 (typical 1 to 20)"""
    minibatch_size: int = setting(64, checks.integer)
    """rows per Adam step of the value fit; 64 (typical 32 to 1024)"""


def fit_values(
    value_fn: StackedValue,
    optimizer: torch.optim.Optimizer,
    obs: torch.Tensor,
    returns: torch.Tensor,
    settings: ValueSettings,
    generators: Sequence[torch.Generator],
) -> torch.Tensor:
    """Regress ``value_fn(obs)`` (M, N) on ``returns`` (M, N) by minibatch Adam;
    returns each member's mean squared error over its last pass, (M,).

    Each step's gradient is taken by hand, without autograd: one forward pass
    that keeps the hidden activations, then the backward pass of the mean
    squared error ``(2 / n) (V - y)`` through
    :meth:`~surprise_lib.learning.jacobian.LinearisedMLP.vjp`. A value fit is
    hundreds of small steps (on HalfCheetah 10 passes over 5,000 rows, 64 at
    a time: 790 per epoch), and in steps this small building and walking
    autograd's graph is a large part of each one."""
    net = value_fn.net
    weights, biases = list(net.weights), list(net.biases)
    squared = torch.zeros(obs.shape[0])  # summed over the last pass
    for k in range(settings.passes):
        batches = member_minibatches(
            obs, returns, size=settings.minibatch_size, generators=generators
        )
        for x, y in batches:
            hidden: list[torch.Tensor] = []
            with torch.no_grad():
                residual = net(x, record=hidden).squeeze(-1) - y
                if k == settings.passes - 1:
                    squared += residual.square().sum(dim=1)
                cotangent = residual.mul_(2 / x.shape[1]).unsqueeze(-1)
                d_weights, d_biases = LinearisedMLP(net, x, hidden).vjp(cotangent)
            for p, g in zip(weights + biases, d_weights + d_biases, strict=True):
                p.grad = g
            optimizer.step()
    return squared / obs.shape[1]
