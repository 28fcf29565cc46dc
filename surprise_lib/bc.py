"""Behaviour cloning: the Student imitates the Teacher's demonstrations.

The Student never sees a reward. It maximises the likelihood of the
Teacher's actions in the Teacher's states, ``mean log pi_S(a_T | s_T)``, by
minibatch Adam (the authors' code: lr 1e-3, 16 minibatches per epoch). A
Gaussian Student learns both a mean and a spread; a categorical one the
Teacher's action frequencies.
"""

from __future__ import annotations

import torch

from surprise_lib.rollout import minibatches as shuffled_minibatches


def imitation_loss(policy: torch.nn.Module, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
    """``-mean log pi(act | obs)``, the negative log-likelihood of the demonstrations."""
    return -policy(obs).log_prob(act).mean()


def behaviour_clone(
    policy: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    obs: torch.Tensor,
    act: torch.Tensor,
    minibatches: int = 16,
    epochs: int = 1,
    generator: torch.Generator | None = None,
) -> list[float]:
    """Fit ``policy`` to demonstrations (obs (N, obs_dim), act (N, ...)) in place.

    Args:
        minibatches: minibatches per pass over the demonstrations (16 in the
            authors' code), so each Adam step sees N / minibatches rows.
        epochs: passes over the demonstrations.

    Returns the loss of every Adam step.
    """
    n = obs.shape[0]
    if n == 0:
        raise ValueError("behaviour cloning needs at least one demonstration, got 0")
    if act.shape[0] != n:
        raise ValueError(f"obs has {n} rows but act has {act.shape[0]}")
    size = max(1, -(-n // minibatches))
    losses = []
    for _ in range(epochs):
        for o, a in shuffled_minibatches(obs, act, size=size, generator=generator):
            loss = imitation_loss(policy, o, a)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
    return losses
