"""Proximal Policy Optimisation with the clipped surrogate (Schulman et al. 2017).

The paper uses PPO only as a baseline without intrinsic reward. One update
makes several passes of minibatch Adam over the batch on

    L = mean(min(rho * A, clip(rho, 1 - eps, 1 + eps) * A)),
    rho = pi_theta(a|s) / pi_old(a|s),

so no single step can move the policy far from the one that collected the
data. The defaults of :class:`PPOSettings` follow garage's PPO: lr 2.5e-4,
10 epochs, minibatch 64, eps = 0.2.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from surprise_lib.core import checks
from surprise_lib.core.settings import Settings, setting
from surprise_lib.learning.stacked import StackedPolicy
from surprise_lib.learning.values import member_minibatches


@dataclass(frozen=True)
class PPOSettings(Settings):
    """The clipped-surrogate update of the PPO baseline."""

    lr: float = setting(2.5e-4, checks.positive)
    """Adam learning rate of the policy; 2.5e-4 (typical 1e-4 to 3e-3)"""
    clip: float = setting(0.2, checks.positive)
    """eps, the clipping range of the probability ratio; 0.2 (typical 0.1-0.3)"""
    passes: int = setting(10, checks.integer)
    """passes over the batch per update; 10 (typical 3-20)"""
    minibatch_size: int = setting(64, checks.integer)
    """rows per Adam step; 64 (typical 32 to 4096)"""


def ppo_steps(
    policy: StackedPolicy,
    optimizer: torch.optim.Optimizer,
    obs: torch.Tensor,
    act: torch.Tensor,
    advantages: torch.Tensor,
    settings: PPOSettings,
    generators: Sequence[torch.Generator],
) -> torch.Tensor:
    """PPO's update of every member in place; each member's mean clipped
    objective over its last pass, (M,)."""
    s = settings
    with torch.no_grad():
        old_logp = policy(obs).log_prob(act)
    total = torch.zeros(obs.shape[0])
    for _ in range(s.passes):
        total = torch.zeros(obs.shape[0])
        batches = member_minibatches(
            obs, act, old_logp, advantages, size=s.minibatch_size, generators=generators
        )
        for o, a, logp, adv in batches:
            ratio = torch.exp(policy(o).log_prob(a) - logp)
            clipped = ratio.clamp(1 - s.clip, 1 + s.clip) * adv
            objective = torch.min(ratio * adv, clipped).mean(dim=1)
            optimizer.zero_grad(set_to_none=True)
            (-objective.sum()).backward()
            optimizer.step()
            total += objective.detach() * o.shape[1]
    return total / obs.shape[1]
