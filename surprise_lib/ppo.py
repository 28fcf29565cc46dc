"""Proximal Policy Optimisation with the clipped surrogate (Schulman et al. 2017).

The paper uses PPO only as a baseline without intrinsic reward. One update
makes several passes of minibatch Adam over the batch on

    L = mean(min(rho * A, clip(rho, 1 - eps, 1 + eps) * A)),
    rho = pi_theta(a|s) / pi_old(a|s),

so no single step can move the policy far from the one that collected the
data. Defaults follow garage's PPO: lr 2.5e-4, 10 epochs, minibatch 64,
eps = 0.2.
"""

from __future__ import annotations

import torch

from surprise_lib.rollout import minibatches


def ppo_step(
    policy: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    obs: torch.Tensor,
    act: torch.Tensor,
    advantages: torch.Tensor,
    clip: float = 0.2,
    epochs: int = 10,
    minibatch_size: int = 64,
    generator: torch.Generator | None = None,
) -> float:
    """Update ``policy`` in place; returns the mean clipped objective of the last epoch.

    Args:
        obs, act, advantages: (N, obs_dim), (N, ...), (N,) the batch.
        clip: eps, the clipping range of the probability ratio.
        epochs, minibatch_size: passes over the batch and rows per Adam step.
    """
    with torch.no_grad():
        old_logp = policy(obs).log_prob(act)
    total = 0.0
    for _ in range(epochs):
        total = 0.0
        batches = minibatches(
            obs, act, old_logp, advantages, size=minibatch_size, generator=generator
        )
        for o, a, logp, adv in batches:
            ratio = torch.exp(policy(o).log_prob(a) - logp)
            objective = torch.min(ratio * adv, ratio.clamp(1 - clip, 1 + clip) * adv).mean()
            optimizer.zero_grad(set_to_none=True)
            (-objective).backward()
            optimizer.step()
            total += objective.item() * len(o)
    return total / obs.shape[0]
