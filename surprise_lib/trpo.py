"""Trust Region Policy Optimisation (Schulman et al. 2015), readable top to bottom.

One update, given a batch of experience and its advantages:

1. the surrogate ``L(theta) = mean(pi_theta(a|s) / pi_old(a|s) * A)`` and its
   gradient ``g``;
2. the natural-gradient direction ``x = F^-1 g``, with ``F`` the Fisher
   matrix (the Hessian of the mean KL between old and new policy), solved by
   conjugate gradient using only Fisher-vector products;
3. the largest step along ``x`` allowed by the trust region,
   ``sqrt(2 delta / x^T F x)``, shrunk by a backtracking line search until the
   surrogate improves and the measured KL is within ``delta``.

Advantages come from generalised advantage estimation (:func:`gae`), and the
value function is regressed on the GAE returns with Adam. Defaults are the
settings of the paper's authors' code (garage): max KL 0.01, 10 CG
iterations, backtracking ratio 0.8 up to 15 times, gamma 0.99, lambda 0.98,
value function Adam lr 2.5e-4 for 10 epochs of minibatch 64.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch.distributions import kl_divergence

from surprise_lib.policies import ValueFunction, flat_params, set_flat_params
from surprise_lib.rollout import minibatches


def gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    next_values: torch.Tensor,
    terminated: torch.Tensor,
    done: torch.Tensor,
    gamma: float = 0.99,
    lam: float = 0.98,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation on time-major (T, N) tensors.

    ``delta_t = r_t + gamma * V(s_{t+1}) * (1 - terminated_t) - V(s_t)`` and
    ``A_t = delta_t + gamma * lam * (1 - done_t) * A_{t+1}``. A terminated step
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
    carry = gamma * lam * (~done).numpy()
    advantages = np.empty_like(deltas_np)
    running = np.zeros_like(deltas_np[0])
    for t in range(len(deltas_np) - 1, -1, -1):
        running = deltas_np[t] + carry[t] * running
        advantages[t] = running
    advantages = torch.from_numpy(advantages)
    return advantages, advantages + values


def conjugate_gradient(
    matrix_vector: Callable[[torch.Tensor], torch.Tensor],
    b: torch.Tensor,
    iterations: int = 10,
    tolerance: float = 1e-10,
) -> torch.Tensor:
    """Approximately solve ``A x = b`` for symmetric positive definite ``A``
    given only ``v -> A v``; exact after ``len(b)`` iterations in exact
    arithmetic."""
    x = torch.zeros_like(b)
    r = b.clone()
    p = b.clone()
    r_dot = r @ r
    for _ in range(iterations):
        if r_dot < tolerance:
            break
        ap = matrix_vector(p)
        alpha = r_dot / (p @ ap)
        x += alpha * p
        r -= alpha * ap
        new_r_dot = r @ r
        p = r + (new_r_dot / r_dot) * p
        r_dot = new_r_dot
    return x


@dataclass
class TRPOStats:
    """What one policy update did."""

    surrogate_before: float
    surrogate_after: float
    kl: float
    backtracks: int
    accepted: bool


def trpo_step(
    policy: torch.nn.Module,
    obs: torch.Tensor,
    act: torch.Tensor,
    advantages: torch.Tensor,
    max_kl: float = 0.01,
    cg_iterations: int = 10,
    backtrack_ratio: float = 0.8,
    max_backtracks: int = 15,
    damping: float = 1e-5,
) -> TRPOStats:
    """One TRPO update of ``policy`` in place.

    Args:
        policy: maps (N, obs_dim) observations to a torch distribution.
        obs, act: (N, obs_dim) and (N, ...) the batch's states and actions.
        advantages: (N,) advantage estimates (already centred if wanted).
        max_kl: trust-region radius delta on the mean KL(pi_old || pi_new).
        cg_iterations: conjugate-gradient iterations for F^-1 g.
        backtrack_ratio, max_backtracks: line-search shrink factor and count.
        damping: added to F's diagonal for a stable solve.

    The update is rejected (parameters restored) if no step in the line
    search both improves the surrogate and satisfies the KL bound.
    """
    params = [p for p in policy.parameters() if p.requires_grad]
    with torch.no_grad():
        old_dist = policy(obs)
        old_logp = old_dist.log_prob(act)

    # One forward pass serves the surrogate and the KL (equal to old here).
    dist = policy(obs)
    objective = (torch.exp(dist.log_prob(act) - old_logp) * advantages).mean()
    grad = torch.cat(
        [g.reshape(-1) for g in torch.autograd.grad(objective, params, retain_graph=True)]
    )

    # Fisher-vector products: differentiate (grad KL . v) once more. The KL's
    # gradient graph is built once and reused for every CG iteration.
    kl = kl_divergence(old_dist, dist).mean()
    grad_kl = torch.cat([g.reshape(-1) for g in torch.autograd.grad(kl, params, create_graph=True)])

    def fisher_vector(v: torch.Tensor) -> torch.Tensor:
        hv = torch.autograd.grad(grad_kl @ v, params, retain_graph=True)
        return torch.cat([h.reshape(-1) for h in hv]) + damping * v

    direction = conjugate_gradient(fisher_vector, grad, cg_iterations)
    curvature = direction @ fisher_vector(direction)
    old_params = flat_params(policy)
    before = objective.item()
    if not torch.isfinite(curvature) or curvature <= 0:
        return TRPOStats(before, before, 0.0, 0, False)
    full_step = math.sqrt(2 * max_kl / curvature.item()) * direction

    with torch.no_grad():
        for k in range(max_backtracks):
            set_flat_params(policy, old_params + backtrack_ratio**k * full_step)
            new_dist = policy(obs)
            ratio = torch.exp(new_dist.log_prob(act) - old_logp)
            after = (ratio * advantages).mean().item()
            new_kl = kl_divergence(old_dist, new_dist).mean().item()
            if new_kl <= max_kl and after > before and math.isfinite(after):
                return TRPOStats(before, after, new_kl, k, True)
        set_flat_params(policy, old_params)
    return TRPOStats(before, before, 0.0, max_backtracks, False)


def fit_value_function(
    value_fn: ValueFunction,
    optimizer: torch.optim.Optimizer,
    obs: torch.Tensor,
    returns: torch.Tensor,
    epochs: int = 10,
    minibatch_size: int = 64,
    generator: torch.Generator | None = None,
) -> float:
    """Regress V(s) on the returns by minibatch Adam; returns the last epoch's
    mean squared error."""
    last_epoch = torch.zeros(())
    for _ in range(epochs):
        last_epoch = torch.zeros(())
        for x, y in minibatches(obs, returns, size=minibatch_size, generator=generator):
            loss = torch.nn.functional.mse_loss(value_fn(x), y)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            last_epoch += loss.detach() * len(x)
    return last_epoch.item() / obs.shape[0]


def centre(advantages: torch.Tensor) -> torch.Tensor:
    """Advantages rescaled to mean 0 and standard deviation 1 (garage's
    ``center_adv``)."""
    return (advantages - advantages.mean()) / (advantages.std() + 1e-8)
