"""Many small networks as one: parameters stacked along a leading member axis.

Training sixteen runs of a 128-wide MLP one after another pays torch's
per-operation overhead sixteen times; stacking their weights as (M, out, in)
tensors and multiplying with :func:`torch.baddbmm` pays it once (the way
model-based RL trains its model ensembles). Autograd differentiates the
stack as a whole; since a member's output depends on its own slice only,
every gradient, and every elementwise optimiser step such as Adam's, stays
per member. (TRPO's Fisher products and the value fit take the same
gradients by hand, :mod:`surprise_lib.learning.jacobian`.)

Bit for bit: with one torch thread, a member's outputs and gradients through
``baddbmm`` are the same in any slot of any batch of two or more members (a
batch of one takes plain GEMM, which rounds differently). Elementwise
functions are computed by vector instructions except for the last few
elements of a tensor, which take a scalar path that rounds transcendental
functions differently. :class:`surprise_lib.engine.loop.BatchLoop` therefore
always trains one ballast member after the real ones: every real member then
has two or more members beside it and never holds a tensor's last elements,
so a run trained alone equals the same run trained beside others. That
holds where the ballast's share of a tensor covers its scalar tail; Adam's
fused kernel, whose tail is up to 15 numbers, meets tensors with one to six
numbers per member (output biases, log-stds), which :class:`MemberAdam`
therefore steps in a copy padded to whole vector blocks.

- :class:`StackedMLP`, an MLP per member, built from M ``nn.Sequential``s;
- :class:`StackedPolicy`, M Gaussian or categorical policies of
  :mod:`surprise_lib.learning.policies`, returning one distribution of batch shape (M, N);
- :class:`StackedValue`, M value functions;
- :class:`MemberAdam`, the Adam that steps them.

Each can write a member back into the module it was built from
(:meth:`StackedMLP.write_member`), which the samplers and the saved policies use.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn
from torch.distributions import Categorical, Distribution, Independent, Normal

from surprise_lib.learning.policies import CategoricalPolicy, GaussianPolicy, ValueFunction

_MINUS_ONE = torch.tensor(-1.0)


class _Tanh(torch.autograd.Function):
    """tanh, computed as ``2 sigmoid(2x) - 1``, with derivatives ``1 - tanh^2``."""

    # The forward takes ``ctx`` itself rather than a ``setup_context``: torch
    # binds a setup_context Function's arguments with ``inspect.signature`` on
    # every call, which cost 2 % of an epoch.
    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        # One buffer, three passes: doubling is exact, so ``-1 + 2 s`` rounds
        # once, as ``(2 s) - 1`` does, whether or not the add is fused.
        y = torch.mul(x, 2)
        torch.sigmoid(y, out=y)
        torch.add(_MINUS_ONE, y, alpha=2, out=y)
        ctx.save_for_backward(y)
        ctx.save_for_forward(y)
        return y

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors
        return torch.ops.aten.tanh_backward(grad, y)

    @staticmethod
    def jvp(ctx, tangent: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors
        return torch.ops.aten.tanh_backward(tangent, y)


def tanh(x: torch.Tensor) -> torch.Tensor:
    """``tanh(x)``, computed as ``2 sigmoid(2x) - 1``.

    The same function; torch's own ``tanh`` on CPU takes several times as
    long as its ``sigmoid`` (measured with one thread: 5.4 ms against 1.2 ms
    on a million floats), and the tanh layers are a large part of a TRPO
    step. The result differs from ``torch.tanh`` by at most about 2e-7; the
    derivatives (reverse and forward mode) are torch's own ``1 - tanh^2``.
    Where no gradient is recorded it skips the Function's bookkeeping (a
    forward-mode tangent then follows torch's own derivatives of the same
    operations).
    """
    if not (torch.is_grad_enabled() and x.requires_grad):
        # In place on one new buffer (in-place operations, unlike ``out=``,
        # carry forward-mode tangents).
        return (2 * x).sigmoid_().mul_(2).sub_(1)
    return _Tanh.apply(x)


ACTIVATIONS = {nn.Tanh: tanh, nn.ReLU: torch.relu}


def weight_grad(grad: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``grad (M, N, out)^T @ x (M, N, in)`` -> (M, out, in): the gradient of a
    stacked linear layer's weights, multiplied with the narrower of its two
    sides first.

    Both orders give the same matrix, but CPU GEMM kernels handle a product
    whose result has a narrow first dimension far better: with one thread a
    value head's (128, 1) weight gradient over 64 rows of 17 members took 254
    microseconds as ``x^T grad`` and 32 as ``(grad^T x)``, and a policy's first
    layer (two inputs) over 1,000 rows 5.2 ms against 0.5 ms the other way
    round."""
    if grad.shape[2] <= x.shape[2]:
        return torch.bmm(grad.transpose(1, 2), x)
    return torch.bmm(x.transpose(1, 2), grad).transpose(1, 2).contiguous()


class _StackedLinear(torch.autograd.Function):
    """``x @ weight^T + bias`` for stacked layers, its weight gradient by :func:`weight_grad`."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(x, weight)
        return torch.baddbmm(bias.unsqueeze(1), x, weight.transpose(1, 2))

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        x, weight = ctx.saved_tensors
        needs_x, needs_weight, needs_bias = ctx.needs_input_grad
        return (
            torch.bmm(grad, weight) if needs_x else None,
            weight_grad(grad, x) if needs_weight else None,
            grad.sum(dim=1) if needs_bias else None,
        )


def stacked_linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """``x (M, N, in) @ weight (M, out, in)^T + bias (M, out)`` -> (M, N, out)."""
    if torch.is_grad_enabled() and (weight.requires_grad or bias.requires_grad or x.requires_grad):
        return _StackedLinear.apply(x, weight, bias)
    return torch.baddbmm(bias.unsqueeze(1), x, weight.transpose(1, 2))


class StackedMLP(nn.Module):
    """M multilayer perceptrons of one shape, evaluated together.

    Args:
        members: M ``nn.Sequential``s of ``nn.Linear`` layers with one kind of
            activation (tanh or ReLU) between them, all of the same sizes (as
            :func:`surprise_lib.learning.policies.mlp` builds them). Their current weights
            are copied; the modules themselves are not kept.
        activate_last: apply the activation after the last layer too (the
            dynamics models' ReLU body ends with one).
    """

    def __init__(self, members: Sequence[nn.Sequential], activate_last: bool = False) -> None:
        super().__init__()
        self.activate_last = activate_last
        if not members:
            raise ValueError("a stack needs at least one member, got 0")
        layers = [[m for m in seq if isinstance(m, nn.Linear)] for seq in members]
        kinds = {type(m) for seq in members for m in seq if not isinstance(m, nn.Linear)}
        if len(kinds) > 1 or not kinds <= set(ACTIVATIONS):
            raise ValueError(
                f"members must share one activation of {list(ACTIVATIONS)}, got {kinds}"
            )
        shapes = {tuple(tuple(layer.weight.shape) for layer in seq) for seq in layers}
        if len(shapes) != 1:
            raise ValueError(f"members must have the same layer shapes, got {sorted(shapes)}")
        self.activation = ACTIVATIONS[kinds.pop()] if kinds else tanh
        self.weights = nn.ParameterList(
            nn.Parameter(torch.stack([seq[i].weight.detach() for seq in layers]))
            for i in range(len(layers[0]))
        )
        self.biases = nn.ParameterList(
            nn.Parameter(torch.stack([seq[i].bias.detach() for seq in layers]))
            for i in range(len(layers[0]))
        )

    @property
    def members(self) -> int:
        return self.weights[0].shape[0]

    def forward(
        self,
        x: torch.Tensor,
        record: list[torch.Tensor] | None = None,
        parameters: tuple[Sequence[torch.Tensor], Sequence[torch.Tensor]] | None = None,
    ) -> torch.Tensor:
        """(M, N, in) -> (M, N, out); each hidden layer's activations are
        appended to ``record`` if it is given. ``parameters``, a list of weights
        and one of biases stacked like this net's but for K members, evaluates
        those instead, at ``x`` (K, N, in)."""
        weights, biases = (self.weights, self.biases) if parameters is None else parameters
        last = len(weights) - 1
        for i, (weight, bias) in enumerate(zip(weights, biases, strict=True)):
            x = stacked_linear(x, weight, bias)
            if i < last or self.activate_last:
                x = self.activation(x)
                if record is not None and i < last:
                    record.append(x)
        return x

    @torch.no_grad()
    def write_member(self, m: int, seq: nn.Sequential) -> None:
        """Copy member ``m``'s weights into ``seq`` (a module of the same shape)."""
        layers = [layer for layer in seq if isinstance(layer, nn.Linear)]
        for layer, weight, bias in zip(layers, self.weights, self.biases, strict=True):
            layer.weight.copy_(weight[m])
            layer.bias.copy_(bias[m])


class StackedPolicy(nn.Module):
    """M policies of :mod:`surprise_lib.learning.policies` (all Gaussian or all categorical).

    ``policy(obs)`` with obs (M, N, obs_dim) returns one distribution of batch
    shape (M, N): ``Independent(Normal)`` with event shape (act_dim,), or
    ``Categorical``.
    """

    def __init__(self, members: Sequence[GaussianPolicy | CategoricalPolicy]) -> None:
        super().__init__()
        kinds = {type(p) for p in members}
        if len(kinds) != 1 or not kinds <= {GaussianPolicy, CategoricalPolicy}:
            raise ValueError(f"members must be all Gaussian or all categorical, got {kinds}")
        self.discrete = kinds == {CategoricalPolicy}
        if self.discrete:
            self.net = StackedMLP([p.logits_net for p in members])
        else:
            self.net = StackedMLP([p.mean_net for p in members])
            self.log_std = nn.Parameter(torch.stack([p.log_std.detach() for p in members]))

    def forward(
        self, obs: torch.Tensor, raw: bool = False, record: list[torch.Tensor] | None = None
    ) -> Distribution | tuple:
        """The distribution at ``obs``; with ``raw``, its parameters instead, as
        a tuple of tensors (:meth:`distribution` turns them into the distribution).
        ``record`` collects the hidden activations (:meth:`StackedMLP.forward`)."""
        out = self.net(obs, record=record)
        parameters = self._head(out, None if self.discrete else self.log_std)
        return parameters if raw else self.distribution(parameters)

    def _head(self, out: torch.Tensor, log_std: torch.Tensor | None) -> tuple[torch.Tensor, ...]:
        """The network's output ``out`` (K, N, ...) as the distribution's parameters."""
        return (out,) if self.discrete else (out, log_std.unsqueeze(1).expand_as(out))

    def split(
        self, flat: torch.Tensor
    ) -> tuple[list[torch.Tensor], list[torch.Tensor], torch.Tensor | None]:
        """The rows of ``flat`` (K, P), laid out as :func:`flat_params` lays out
        this stack's parameters, as K members' weights, biases and log-std
        (``None`` for a categorical policy), shaped like this stack's."""
        names = [name for name, _ in self.named_parameters()]
        parts = dict(zip(names, split_flat(list(self.parameters()), flat), strict=True))
        layers = range(len(self.net.weights))
        weights = [parts[f"net.weights.{i}"] for i in layers]
        return weights, [parts[f"net.biases.{i}"] for i in layers], parts.get("log_std")

    def join(
        self,
        weights: Sequence[torch.Tensor],
        biases: Sequence[torch.Tensor],
        log_std: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """K members' weights, biases and log-std as one (K, P) tensor, laid out
        as :func:`flat_params` lays out this stack's parameters (:meth:`split`
        undone)."""
        parts = {f"net.weights.{i}": w for i, w in enumerate(weights)}
        parts.update({f"net.biases.{i}": b for i, b in enumerate(biases)})
        if log_std is not None:
            parts["log_std"] = log_std
        rows = weights[0].shape[0]
        names = [name for name, _ in self.named_parameters()]
        return torch.cat([parts[name].reshape(rows, -1) for name in names], dim=1)

    def at(self, flat: torch.Tensor, obs: torch.Tensor) -> Distribution:
        """The distribution at ``obs`` (K, N, obs_dim) of K members whose
        parameters are the rows of ``flat`` (K, P), laid out as :func:`flat_params`
        lays out this stack's: as :meth:`forward` computes it, member by member,
        without writing them into the stack (TRPO's line search tries its
        candidate steps on the members still searching, and only on them)."""
        weights, biases, log_std = self.split(flat)
        out = self.net(obs, parameters=(weights, biases))
        return self.distribution(self._head(out, log_std))

    def distribution(self, parameters: tuple[torch.Tensor, ...]) -> Distribution:
        """(M, N, K) logits, or (M, N, act_dim) means and log-stds, as a distribution."""
        if self.discrete:
            return Categorical(logits=parameters[0], validate_args=False)
        mean, log_std = parameters
        normal = Normal(mean, log_std.exp(), validate_args=False)
        return Independent(normal, 1, validate_args=False)

    @torch.no_grad()
    def write_member(self, m: int, policy: GaussianPolicy | CategoricalPolicy) -> None:
        """Copy member ``m`` into ``policy`` (one of the kind it was built from)."""
        if self.discrete:
            self.net.write_member(m, policy.logits_net)
        else:
            self.net.write_member(m, policy.mean_net)
            policy.log_std.copy_(self.log_std[m])


class StackedValue(nn.Module):
    """M value functions: (M, N, obs_dim) -> (M, N)."""

    def __init__(self, members: Sequence[ValueFunction]) -> None:
        super().__init__()
        self.net = StackedMLP([v.net for v in members])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs).squeeze(-1)

    def write_member(self, m: int, value_fn: ValueFunction) -> None:
        self.net.write_member(m, value_fn.net)


def take_rows(t: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``t[m, idx[m]]`` for every member m: rows of (M, N, ...) ``t`` -> (M, K, ...)
    for indices ``idx`` (M, K).

    The same numbers as ``t[torch.arange(M)[:, None], idx]``, taken as one
    ``index_select`` on the members' rows laid end to end: on CPU that took a
    third of the time of the advanced indexing (17 members' 1,000 rows of
    five numbers)."""
    m, n = t.shape[:2]
    flat = (idx + torch.arange(m).unsqueeze(1) * n).reshape(-1)
    return t.reshape(m * n, *t.shape[2:]).index_select(0, flat).reshape(m, -1, *t.shape[2:])


def flat_grad(output: torch.Tensor, params: Sequence[torch.Tensor], **kwargs: bool) -> torch.Tensor:
    """The gradient of ``output`` with respect to stacked ``params`` as (M, P):
    member m's row is its own parameters' gradient, flattened in order."""
    grads = torch.autograd.grad(output, params, **kwargs)
    return torch.cat([g.reshape(g.shape[0], -1) for g in grads], dim=1)


def flat_params(params: Sequence[torch.Tensor]) -> torch.Tensor:
    """Stacked parameters as one (M, P) tensor (a copy)."""
    return torch.cat([p.detach().reshape(p.shape[0], -1) for p in params], dim=1)


def split_flat(params: Sequence[torch.Tensor], flat: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """An (K, P) tensor cut into tensors shaped like stacked ``params`` but for
    K members, K = M or any other number (contiguous copies: a member's
    arithmetic must not depend on its neighbours' memory layout)."""
    sizes = [p[0].numel() for p in params]
    return tuple(
        part.reshape(flat.shape[0], *p.shape[1:]).contiguous()
        for p, part in zip(params, flat.split(sizes, dim=1), strict=True)
    )


@torch.no_grad()
def set_flat_params(params: Sequence[torch.Tensor], flat: torch.Tensor) -> None:
    """Write an (M, P) tensor back into stacked ``params`` (the inverse of :func:`flat_params`)."""
    for p, part in zip(params, split_flat(params, flat), strict=True):
        p.copy_(part)


#: A stacked parameter whose members each hold a multiple of this many numbers
#: leaves no element to the scalar loop of any CPU vector width (16 floats at most).
_WHOLE_BLOCKS = 16


class MemberAdam(torch.optim.Adam):
    """``torch.optim.Adam(params, lr=lr, fused=True)`` for stacked parameters,
    each member's step taken the same way in a batch of any size.

    The fused kernel updates a tensor's elements in vector blocks, and the
    last ``numel % width`` of them (``width`` 8 floats with AVX2, 16 with
    AVX512) in a scalar loop that computes in double and so rounds otherwise.
    The ballast owns that tail only when it holds at least ``width - 1``
    numbers of the tensor; a value head's bias holds one per member, a
    policy's output bias or log-std one to three (six on HalfCheetah). There
    which members fall in the tail would depend on the batch's size and on
    the member's slot, and the occasional 1-ulp differences this makes grow
    into different histories within epochs.

    So a parameter whose members hold ``k`` numbers, ``k`` not a multiple of
    16, is stepped in a padded copy: each member's ``k`` numbers followed by
    zeros up to the next multiple of 16, so that every number of every member
    takes the vector path, in every batch (the kernel is elementwise; the
    padding's zeros stay zero). The copy is stepped in one call and copied
    back. Any other parameter has no tail and is stepped whole. With one
    torch thread (as :mod:`surprise_lib.learning.stacked` requires) every
    member's arithmetic is thus the same alone and in a batch.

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
        params, grads, exp_avgs, exp_avg_sqs, steps, padded = [], [], [], [], [], []
        for p in group["params"]:
            if p.grad is None:
                continue
            state = self.state[p]
            if not state:  # as torch.optim.Adam initialises a fused group's state
                state["step"] = torch.zeros((), dtype=torch.float32, device=p.device)
                state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
            steps.append(state["step"])
            tensors = (p, p.grad, state["exp_avg"], state["exp_avg_sq"])
            members, k = p.shape[0], p[0].numel()
            if k % _WHOLE_BLOCKS:
                pad = _WHOLE_BLOCKS - k % _WHOLE_BLOCKS
                copies = tuple(
                    torch.cat([t.reshape(members, k), t.new_zeros(members, pad)], dim=1)
                    for t in tensors
                )
                padded.append((tensors, copies, k))
                tensors = copies
            for into, t in zip((params, grads, exp_avgs, exp_avg_sqs), tensors, strict=True):
                into.append(t)
        if not params:
            return
        torch._foreach_add_(steps, 1)  # as torch.optim.Adam counts a fused group's steps
        beta1, beta2 = group["betas"]
        torch._fused_adam_(
            params, grads, exp_avgs, exp_avg_sqs, [], steps,
            amsgrad=False, lr=group["lr"], beta1=beta1, beta2=beta2,
            weight_decay=group["weight_decay"], eps=group["eps"], maximize=False,
        )  # fmt: skip
        for (p, _, exp_avg, exp_avg_sq), (p_pad, _, avg_pad, sq_pad), k in padded:
            for t, t_pad in ((p, p_pad), (exp_avg, avg_pad), (exp_avg_sq, sq_pad)):
                t.view(t.shape[0], k).copy_(t_pad[:, :k])
