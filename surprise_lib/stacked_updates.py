"""The learners' updates for M stacked members at once.

Each function is the batched form of one update of the library, with the same
mathematics, the data of member m in row m of every (M, N, ...) tensor and
one random generator per member:

- :func:`member_minibatches`, each member's own shuffled pass;
- :func:`fit_values`, the value-function regression
  (:func:`surprise_lib.learning.fit_value_function`);
- :func:`trpo_steps`, TRPO (:func:`surprise_lib.trpo.trpo_step`);
- :func:`ppo_steps`, PPO's clipped surrogate (:func:`surprise_lib.ppo.ppo_step`);
- :func:`clone_students`, behaviour cloning (:func:`surprise_lib.bc.behaviour_clone`);
- :class:`MemberAdam`, the Adam that steps the stacked networks.

Gradients come from one backward pass of the members' summed losses: the
sum's derivative with respect to each member's loss is exactly one, so each
member receives its own gradient. TRPO's Fisher matrix of the summed KLs is
block diagonal, so one Hessian-vector product serves every member, and
conjugate gradient and the line search keep their scalars per member.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import torch
from torch.distributions import kl_divergence

from surprise_lib.bc import CloneSettings
from surprise_lib.learning import ValueSettings
from surprise_lib.ppo import PPOSettings
from surprise_lib.stacked import (
    StackedPolicy,
    flat_grad,
    flat_params,
    set_flat_params,
    split_flat,
)
from surprise_lib.trpo import TRPOSettings

#: A stacked parameter whose members each hold a multiple of this many numbers
#: leaves no element to the scalar loop of any CPU vector width (16 floats at most).
_WHOLE_BLOCKS = 16


class MemberAdam(torch.optim.Adam):
    """``torch.optim.Adam(params, lr=lr, fused=True)`` for stacked parameters,
    each member's step taken exactly as in a batch of one.

    The fused kernel updates a tensor's elements in vector blocks, and the
    last ``numel % width`` of them (``width`` 8 floats with AVX2, 16 with
    AVX512) in a scalar loop that computes in double and so rounds otherwise.
    The ballast owns that tail only when it holds at least ``width - 1``
    numbers of the tensor; a value head's bias holds one per member, a
    policy's output bias or log-std one to three (six on HalfCheetah). There
    which members fall in the tail depends on the batch's size and on the
    member's slot: with AVX2 a value head's bias took the scalar path in a
    run alone (2 numbers with its ballast, both in the tail) but the vector
    path in slots 0-15 of a batch of 20 (21 numbers), and the occasional
    1-ulp differences this makes grow into different histories within epochs.

    So a parameter whose members hold ``k`` numbers, ``k`` not a multiple of
    16, is stepped one member at a time, each in a tensor of its own laid out
    as in a batch of one (its ``k`` numbers, then ``k`` zeros where the
    ballast's would be; the kernel is elementwise, so only their count
    matters), and copied back. Any other parameter has no tail in either
    layout and is stepped whole, as before. With one torch thread (as
    :mod:`surprise_lib.stacked` requires) every member's arithmetic is thus
    its run alone's, and a batch of one keeps its bits.

    The state (``step``, ``exp_avg``, ``exp_avg_sq``) and ``state_dict`` are
    those of ``torch.optim.Adam(..., fused=True)``: either loads the other's.
    """

    def __init__(self, params, lr: float) -> None:
        super().__init__(params, lr=lr, fused=True)

    @torch.no_grad()
    def step(self, closure=None) -> None:
        if closure is not None:
            raise ValueError("MemberAdam.step takes no closure")
        for group in self.param_groups:
            if group["amsgrad"] or group["maximize"] or group["decoupled_weight_decay"]:
                raise ValueError("MemberAdam steps plain Adam only")
            self._step_group(group)

    def _step_group(self, group: dict) -> None:
        params, grads, exp_avgs, exp_avg_sqs, steps, twins = [], [], [], [], [], []
        counts = []
        for p in group["params"]:
            if p.grad is None:
                continue
            state = self.state[p]
            if not state:  # as torch.optim.Adam initialises a fused group's state
                state["step"] = torch.zeros((), dtype=torch.float32, device=p.device)
                state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
            counts.append(state["step"])
            tensors = (p, p.grad, state["exp_avg"], state["exp_avg_sq"])
            members, k = p.shape[0], p[0].numel()
            if k % _WHOLE_BLOCKS == 0:
                for into, t in zip((params, grads, exp_avgs, exp_avg_sqs), tensors, strict=True):
                    into.append(t)
                steps.append(state["step"])
                continue
            alone = [
                torch.cat([t.reshape(members, k), t.new_zeros(members, k)], dim=1) for t in tensors
            ]
            for into, t in zip((params, grads, exp_avgs, exp_avg_sqs), alone, strict=True):
                into.extend(t.unbind(0))
            steps.extend([state["step"]] * members)  # the kernel only reads it
            twins.append((tensors, alone, k))
        if not params:
            return
        torch._foreach_add_(counts, 1)  # as torch.optim.Adam counts a fused group's steps
        beta1, beta2 = group["betas"]
        torch._fused_adam_(
            params, grads, exp_avgs, exp_avg_sqs, [], steps,
            amsgrad=False, lr=group["lr"], beta1=beta1, beta2=beta2,
            weight_decay=group["weight_decay"], eps=group["eps"], maximize=False,
        )  # fmt: skip
        for (p, _, exp_avg, exp_avg_sq), (p_alone, _, avg_alone, sq_alone), k in twins:
            for t, t_alone in ((p, p_alone), (exp_avg, avg_alone), (exp_avg_sq, sq_alone)):
                t.view(t.shape[0], k).copy_(t_alone[:, :k])


def member_minibatches(
    *tensors: torch.Tensor, size: int, generators: Sequence[torch.Generator]
) -> Iterator[tuple[torch.Tensor, ...]]:
    """One shuffled pass over (M, N, ...) tensors, ``size`` rows of every member
    at a time; member m's order is drawn from ``generators[m]`` as
    :func:`surprise_lib.learning.minibatches` draws it."""
    m, n = tensors[0].shape[:2]
    order = torch.stack([torch.randperm(n, generator=g) for g in generators])
    rows = torch.arange(m).unsqueeze(1)
    yield from zip(*(t[rows, order].split(size, dim=1) for t in tensors), strict=True)


def centre(advantages: torch.Tensor) -> torch.Tensor:
    """(M, N) advantages rescaled per member to mean 0 and standard deviation 1."""
    mean = advantages.mean(dim=1, keepdim=True)
    return (advantages - mean) / (advantages.std(dim=1, keepdim=True) + 1e-8)


def fit_values(
    value_fn: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    obs: torch.Tensor,
    returns: torch.Tensor,
    settings: ValueSettings,
    generators: Sequence[torch.Generator],
) -> torch.Tensor:
    """Regress ``value_fn(obs)`` (M, N) on ``returns`` (M, N) by minibatch Adam;
    returns each member's mean squared error over its last pass, (M,)."""
    last_pass = torch.zeros(obs.shape[0])
    for _ in range(settings.passes):
        last_pass = torch.zeros(obs.shape[0])
        batches = member_minibatches(
            obs, returns, size=settings.minibatch_size, generators=generators
        )
        for x, y in batches:
            loss = (value_fn(x) - y).square().mean(dim=1)
            optimizer.zero_grad(set_to_none=True)
            loss.sum().backward()
            optimizer.step()
            last_pass += loss.detach() * x.shape[1]
    return last_pass / obs.shape[1]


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
    stops there, as :func:`surprise_lib.trpo.conjugate_gradient` does."""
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
    policy: StackedPolicy, obs: torch.Tensor, old_raw: tuple[torch.Tensor, ...], cg_damping: float
):
    """``v (M, P) -> (F + cg_damping I) v``, with ``F`` each member's Fisher matrix
    of its mean KL at the current policy (``old_raw``: its distribution parameters).

    At the old policy the KL's Hessian is ``J^T H J``: ``J`` the Jacobian of the
    distribution parameters with respect to the weights, ``H`` the KL's Hessian
    in those parameters. Each product takes ``J v`` by forward-mode
    differentiation, ``H`` by double backward on the small output tensor
    alone, and ``J^T`` by one reverse pass: about half the work of double
    backward through the whole network, for the same matrix.
    """
    names = [name for name, _ in policy.named_parameters()]
    params = tuple(p.detach() for _, p in policy.named_parameters())

    def raw(*weights: torch.Tensor) -> tuple[torch.Tensor, ...]:
        named = dict(zip(names, weights, strict=True))
        return torch.func.functional_call(policy, named, (obs,), {"raw": True})

    _, pullback = torch.func.vjp(raw, *params)
    at = tuple(part.detach().requires_grad_() for part in old_raw)
    kl = kl_divergence(policy.distribution(old_raw), policy.distribution(at)).mean(dim=1)
    grad_kl = torch.autograd.grad(kl.sum(), at, create_graph=True)

    def product(v: torch.Tensor) -> torch.Tensor:
        _, jv = torch.func.jvp(raw, params, split_flat(params, v))
        terms = sum((g * t).sum() for g, t in zip(grad_kl, jv, strict=True))
        hjv = torch.autograd.grad(terms, at, retain_graph=True)
        back = pullback(tuple(h.contiguous() for h in hjv))
        return torch.cat([b.reshape(b.shape[0], -1) for b in back], dim=1) + cg_damping * v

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
    with torch.no_grad():
        old_raw = policy(obs, raw=True)
        old_dist = policy.distribution(old_raw)
        old_logp = old_dist.log_prob(act)
    dist = policy(obs)
    objective = (torch.exp(dist.log_prob(act) - old_logp) * advantages).mean(dim=1)
    grad = flat_grad(objective.sum(), params)
    fisher = fisher_product(policy, obs, old_raw, s.cg_damping)
    direction = conjugate_gradients(fisher, grad, cg_iterations=s.cg_iterations)
    curvature = (direction * fisher(direction)).sum(dim=1)
    before = objective.detach()
    old_params = flat_params(params)
    # A member with no usable curvature takes no step (decided, not accepted).
    decided = ~(torch.isfinite(curvature) & (curvature > 0))
    scale = torch.sqrt(2 * s.max_kl / torch.where(decided, 1.0, curvature))
    full_step = scale.unsqueeze(1) * direction
    accepted = torch.zeros_like(decided)
    new_kl = torch.zeros(len(before))
    backtracks = torch.where(decided, 0, s.max_backtracks)
    chosen = old_params.clone()
    with torch.no_grad():
        for k in range(s.max_backtracks):
            if decided.all():
                break
            candidate = old_params + s.backtrack_ratio**k * full_step
            set_flat_params(params, candidate)
            new_dist = policy(obs)
            after = (torch.exp(new_dist.log_prob(act) - old_logp) * advantages).mean(dim=1)
            kl_k = kl_divergence(old_dist, new_dist).mean(dim=1)
            ok = ~decided & (kl_k <= s.max_kl) & (after > before) & torch.isfinite(after)
            chosen = torch.where(ok.unsqueeze(1), candidate, chosen)
            new_kl = torch.where(ok, kl_k, new_kl)
            backtracks = torch.where(ok, k, backtracks)
            accepted |= ok
            decided |= ok
        set_flat_params(params, chosen)
    return TRPOStepStats(new_kl, backtracks, accepted)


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
            loss = -policy(o).log_prob(a).mean(dim=1)
            optimizer.zero_grad(set_to_none=True)
            loss.sum().backward()
            optimizer.step()
            losses.append(loss.detach())
    return torch.stack(losses, dim=1)
