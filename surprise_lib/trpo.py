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

The advantages come from :func:`surprise_lib.learning.gae`. The defaults of
:class:`TRPOSettings` are those of the paper's authors' code (garage): max KL
0.01, 10 CG iterations, backtracking ratio 0.8 up to 15 times, damping 1e-5.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch.distributions import kl_divergence
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from surprise_lib import checks
from surprise_lib.settings import Settings, setting


@dataclass(frozen=True)
class TRPOSettings(Settings):
    """The trust-region step: its radius, the CG solve and the line search."""

    max_kl: float = setting(0.01, checks.positive)
    """trust-region radius delta on the mean KL(pi_old || pi_new); 0.01 (typical 0.001-0.05)"""
    cg_iterations: int = setting(10, checks.integer)
    """conjugate-gradient iterations for F^-1 g; 10 (typical 5-20)"""
    cg_damping: float = setting(1e-5, checks.non_negative)
    """added to the Fisher matrix's diagonal; garage 1e-5, sb3-contrib 0.1"""
    backtrack_ratio: float = setting(0.8, checks.unit_interval)
    """line-search shrink factor per backtrack; 0.8 (typical 0.5-0.9)"""
    max_backtracks: int = setting(15, checks.integer)
    """line-search steps before the update is rejected; 15 (typical 10-20)"""


def conjugate_gradient(
    matrix_vector: Callable[[torch.Tensor], torch.Tensor],
    b: torch.Tensor,
    cg_iterations: int,
    tolerance: float = 1e-10,
) -> torch.Tensor:
    """Approximately solve ``A x = b`` for symmetric positive definite ``A``
    given only ``v -> A v``; at most ``cg_iterations`` iterations (exact
    after ``len(b)`` in exact arithmetic)."""
    x = torch.zeros_like(b)
    r = b.clone()
    p = b.clone()
    r_dot = r @ r
    for _ in range(cg_iterations):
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


def fisher_vector_product(
    grad_kl: torch.Tensor, params: Sequence[torch.Tensor], v: torch.Tensor, cg_damping: float
) -> torch.Tensor:
    """``(F + cg_damping I) v``, with ``F`` the Hessian of the mean KL at the old policy.

    ``grad_kl`` is the flat gradient of the KL with respect to ``params``,
    built with ``create_graph=True``; differentiating ``grad_kl . v`` once more
    gives the Hessian-vector product without ever forming ``F``. The graph is
    kept, so one ``grad_kl`` serves every CG iteration.
    """
    hv = torch.autograd.grad(grad_kl @ v, params, retain_graph=True)
    return torch.cat([h.reshape(-1) for h in hv]) + cg_damping * v


def trpo_step(
    policy: torch.nn.Module,
    obs: torch.Tensor,
    act: torch.Tensor,
    advantages: torch.Tensor,
    settings: TRPOSettings | None = None,
) -> TRPOStats:
    """One TRPO update of ``policy`` in place.

    Args:
        policy: maps (N, obs_dim) observations to a torch distribution.
        obs, act: (N, obs_dim) and (N, ...) the batch's states and actions.
        advantages: (N,) advantage estimates (already centred if wanted).
        settings: the trust region, CG and line search (:class:`TRPOSettings`).

    The update is rejected (parameters restored) if no step in the line
    search both improves the surrogate and satisfies the KL bound.

    The Fisher-vector products are autograd's double backward through the
    batch's mean KL.
    """
    s = settings or TRPOSettings()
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
    kl = kl_divergence(old_dist, dist).mean()
    grad_kl = torch.cat([g.reshape(-1) for g in torch.autograd.grad(kl, params, create_graph=True)])

    def fisher(v: torch.Tensor) -> torch.Tensor:
        return fisher_vector_product(grad_kl, params, v, s.cg_damping)

    direction = conjugate_gradient(fisher, grad, cg_iterations=s.cg_iterations)
    curvature = direction @ fisher(direction)
    old_params = parameters_to_vector(params).detach().clone()
    before = objective.item()
    if not torch.isfinite(curvature) or curvature <= 0:
        return TRPOStats(before, before, 0.0, 0, False)
    full_step = math.sqrt(2 * s.max_kl / curvature.item()) * direction

    with torch.no_grad():
        for k in range(s.max_backtracks):
            vector_to_parameters(old_params + s.backtrack_ratio**k * full_step, params)
            new_dist = policy(obs)
            ratio = torch.exp(new_dist.log_prob(act) - old_logp)
            after = (ratio * advantages).mean().item()
            new_kl = kl_divergence(old_dist, new_dist).mean().item()
            if new_kl <= s.max_kl and after > before and math.isfinite(after):
                return TRPOStats(before, after, new_kl, k, True)
        vector_to_parameters(old_params, params)
    return TRPOStats(before, before, 0.0, s.max_backtracks, False)
