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

Written for M stacked policies at once (:mod:`surprise_lib.learning.values` on the
layout; a run alone is M = 1). The Fisher matrix of the members' summed KLs
is block diagonal, so one Fisher-vector product serves every member, and
conjugate gradient and the line search keep their scalars per member. Each
try of the line search is evaluated on the members still searching only
(:func:`searching`), with the bits of the whole stack's evaluation.

The advantages come from :func:`surprise_lib.learning.values.gae`. The defaults of
:class:`TRPOSettings` are those of the paper's authors' code (garage): max KL
0.01, 10 CG iterations, backtracking ratio 0.8 up to 15 times, damping 1e-5.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.distributions import kl_divergence

from surprise_lib.core import checks
from surprise_lib.core.settings import Settings, setting
from surprise_lib.learning.jacobian import LinearisedMLP
from surprise_lib.learning.stacked import (
    StackedPolicy,
    flat_grad,
    flat_params,
    set_flat_params,
)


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


@dataclass
class TRPOStepStats:
    """What one TRPO update did to each member, each (M,)."""

    kl: torch.Tensor
    backtracks: torch.Tensor
    accepted: torch.Tensor


def conjugate_gradients(
    matrix_vector, b: torch.Tensor, cg_iterations: int, tolerance: float = 1e-10
) -> torch.Tensor:
    """Solve ``A_m x_m = b_m`` for every row m of ``b`` (M, P), given
    ``v -> A v`` row by row; a member whose residual falls below ``tolerance``
    stops there (its further iterations would divide by a vanishing residual)."""
    x = torch.zeros_like(b)
    r, p = b.clone(), b.clone()
    r_dot = (r * r).sum(dim=1)
    for _ in range(cg_iterations):
        active = r_dot >= tolerance
        if not active.any():
            break
        ap = matrix_vector(p)
        alpha = (r_dot / (p * ap).sum(dim=1)).unsqueeze(1)
        keep = active.unsqueeze(1)
        x = torch.where(keep, x + alpha * p, x)
        r = torch.where(keep, r - alpha * ap, r)
        new_r_dot = torch.where(active, (r * r).sum(dim=1), r_dot)
        p = torch.where(keep, r + (new_r_dot / r_dot).unsqueeze(1) * p, p)
        r_dot = new_r_dot
    return x


def fisher_product(
    policy: StackedPolicy,
    obs: torch.Tensor,
    old_raw: tuple[torch.Tensor, ...],
    cg_damping: float,
    hidden: list[torch.Tensor] | None = None,
):
    """``v (M, P) -> (F + cg_damping I) v``, with ``F`` each member's Fisher matrix
    of its mean KL at the current policy (``old_raw``: its distribution
    parameters at ``obs``; ``hidden``: the policy network's hidden activations
    there, if a forward pass recorded them).

    At the old policy the KL's Hessian is ``J^T H J``: ``J`` the Jacobian of the
    distribution parameters with respect to the weights, ``H`` the KL's Hessian
    in those parameters, which is known in closed form at the old policy:

    - a Gaussian's mean ``mu`` with standard deviation ``sigma``: ``1 / sigma^2``
      per action dimension; its log-standard deviation (one per dimension,
      shared by every state): ``2``; no cross term;
    - a categorical's logits with probabilities ``p``: ``diag(p) - p p^T``;

    each divided by N for the mean over the N states. ``J v`` and ``J^T u``
    are taken by hand (:class:`~surprise_lib.learning.jacobian.LinearisedMLP`)
    from one forward pass's activations, so that a product costs four matrix
    products per hidden layer and no second forward pass.
    """
    net = policy.net
    linear = LinearisedMLP(net, obs, hidden)
    n = obs.shape[1]
    if policy.discrete:
        probs = torch.softmax(old_raw[0], dim=-1)

        def curvature(u: torch.Tensor) -> torch.Tensor:
            pu = probs * u
            return (pu - probs * pu.sum(dim=-1, keepdim=True)) / n
    else:
        precision = torch.exp(-2 * old_raw[1][:, :1]) / n  # (M, 1, act_dim)

        def curvature(u: torch.Tensor) -> torch.Tensor:
            return u * precision

    def product(v: torch.Tensor) -> torch.Tensor:
        d_weights, d_biases, d_log_std = policy.split(v)
        g_weights, g_biases = linear.vjp(curvature(linear.jvp(d_weights, d_biases)))
        flat = policy.join(g_weights, g_biases, None if policy.discrete else 2 * d_log_std)
        return flat + cg_damping * v

    return product


def trpo_steps(
    policy: StackedPolicy,
    obs: torch.Tensor,
    act: torch.Tensor,
    advantages: torch.Tensor,
    settings: TRPOSettings,
) -> TRPOStepStats:
    """One TRPO update of every member of ``policy`` in place.

    ``obs`` (M, N, obs_dim), ``act`` (M, N, ...), ``advantages`` (M, N). A
    member whose line search finds no step that improves its surrogate within
    the trust region keeps its parameters.
    """
    s = settings
    params = list(policy.parameters())
    hidden: list[torch.Tensor] = []
    raw = policy(obs, raw=True, record=hidden)
    old_raw = tuple(part.detach() for part in raw)
    with torch.no_grad():
        old_dist = policy.distribution(old_raw)
        old_logp = old_dist.log_prob(act)
    logp = policy.distribution(raw).log_prob(act)
    objective = (torch.exp(logp - old_logp) * advantages).mean(dim=1)
    grad = flat_grad(objective.sum(), params)
    fisher = fisher_product(policy, obs, old_raw, s.cg_damping, hidden)
    direction = conjugate_gradients(fisher, grad, cg_iterations=s.cg_iterations)
    curvature = (direction * fisher(direction)).sum(dim=1)
    before = objective.detach()
    old_params = flat_params(params)
    # A member with no usable curvature takes no step (decided, not accepted).
    decided = ~(torch.isfinite(curvature) & (curvature > 0))
    scale = torch.sqrt(2 * s.max_kl / torch.where(decided, 1.0, curvature))
    full_step = scale.unsqueeze(1) * direction
    accepted = torch.zeros_like(decided)
    new_kl = torch.zeros(len(before), dtype=before.dtype)
    backtracks = torch.where(decided, 0, s.max_backtracks)
    chosen = old_params.clone()
    with torch.no_grad():
        for k in range(s.max_backtracks):
            rows = searching(decided)
            if rows is None:
                break
            # Only the members still searching try the k-th step (see searching).
            candidate = old_params[rows] + s.backtrack_ratio**k * full_step[rows]
            new_dist = policy.at(candidate, obs[rows])
            old_k = policy.distribution(member_rows(old_raw, rows))
            change = new_dist.log_prob(act[rows]) - old_logp[rows]
            after = (torch.exp(change) * advantages[rows]).mean(dim=1)
            kl_k = kl_divergence(old_k, new_dist).mean(dim=1)
            improved = (after > before[rows]) & torch.isfinite(after)
            ok = ~decided[rows] & (kl_k <= s.max_kl) & improved
            found = rows[ok]
            chosen[found], new_kl[found], backtracks[found] = candidate[ok], kl_k[ok], k
            accepted[found] = decided[found] = True
        set_flat_params(params, chosen)
    return TRPOStepStats(new_kl, backtracks, accepted)


def searching(decided: torch.Tensor) -> torch.Tensor | None:
    """The members whose line search goes on (``decided`` False), as indices,
    with the stack's last member after them; None when every member has decided.

    The members that decided have nothing left to compute, and a batch's
    members need anywhere from no backtracks to all of them, so evaluating only
    the rest saves a large part of the line search. A member's numbers do not
    depend on its batch-mates so long as it is neither alone nor last
    (:mod:`surprise_lib.learning.stacked`; a batch's ballast is its last
    member), so every evaluation ends with the stack's last member, searching
    or not, and a member searching alone is evaluated beside it (the first
    member joins a ballast searching alone). The rows of members that have
    decided go unused. A stack of one stays one."""
    rows = torch.nonzero(~decided).squeeze(1)
    if rows.numel() == 0:
        return None
    last = decided.numel() - 1
    if last == 0:
        return rows
    rows = torch.cat([rows[rows != last], rows.new_tensor([last])])
    return rows if rows.numel() > 1 else rows.new_tensor([0, last])


def member_rows(raw: tuple[torch.Tensor, ...], rows: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Distribution parameters ``raw`` (logits, or means and log-stds, each
    (M, N, ...)) of the members ``rows``, laid out as the stack lays them out:
    a Gaussian's log-std stays one row per member, expanded over the N states."""
    if len(raw) == 1:
        return (raw[0][rows],)
    mean, log_std = raw
    return mean[rows], log_std[rows, :1].expand(-1, mean.shape[1], -1)
