"""Explicit forward and backward passes of the small MLPs, and Adam on one flat vector.

At this project's sizes (hidden layers of 64 to 256, minibatches of 64 or 256
rows) a step through autograd and ``torch.optim.Adam`` costs several times its
arithmetic in framework overhead. :class:`FlatMLP` takes the step by hand: for
one fit it copies a module's weights and Adam moments into flat float32
vectors, runs every minibatch on preallocated buffers (matrix products through
torch, which obeys ``torch.set_num_threads``; elementwise work through numpy
views of the same memory) and writes weights, gradient and Adam's state back at
the end. The networks stay torch modules; learners with ``fast=True`` come here.

The mathematics. An MLP with layers l = 1..L reads h_0 = x (N rows) and computes

    a_l = h_{l-1} W_l^T + b_l,    h_l = f_l(a_l),

f_l = tanh or relu for the hidden layers and the identity for the last one.
Given delta_L = dL/da_L, the backward pass is

    dL/dW_l = delta_l^T h_{l-1},  dL/db_l = sum over rows of delta_l,
    delta_{l-1} = (delta_l W_l) * f'_{l-1},  tanh' = 1 - h^2,  relu' = [h > 0],

and the forward-mode (Jacobian-vector) product along a parameter direction
(dW_l, db_l), starting from dh_0 = 0, is

    da_l = h_{l-1} dW_l^T + dh_{l-1} W_l^T + db_l,   dh_l = f'_l * da_l.

The losses give delta_L through the network's output (per row; w = dL/dlog pi):

- value fit: L = mean (v - y)^2, dL/dv = 2 (v - y) / N;
- Gaussian policy, z = (a - mu) / sigma, sigma = exp(log_std) a parameter:
  log pi = -|z|^2 / 2 - sum log sigma - D log(2 pi) / 2, so
  dL/dmu = w z / sigma and dL/dlog_std = sum_rows w (z^2 - 1);
- categorical policy, p = softmax(l): log pi = l_a - logsumexp(l), dL/dl = w (onehot(a) - p);
- behaviour cloning: L = -mean log pi, w = -1/N;
- PPO: L = -mean min(rho A, clip(rho, 1-eps, 1+eps) A), rho = exp(log pi - log pi_old):
  w = -rho A c / N, with c = 1 where rho A is the smaller term, [rho inside the
  clip range] where the clipped one is, and torch.min's rule for ties (half each);
- dynamics: output [m, r], log-variance s = low + softplus(high - softplus(high - r) - low),
  L = mean_rows sum_j ((y - m)^2 e^{-s} + s + log 2 pi) / 2, so
  dL/dm = -(y - m) e^{-s} / N, dL/ds = (1 - (y - m)^2 e^{-s}) / (2N) and
  ds/dr = sigmoid(high - softplus(high - r) - low) * sigmoid(high - r).

TRPO's Fisher matrix, the Hessian of the mean KL(pi_old || pi) at pi_old, is
F = J^T M J / N with J the Jacobian of the network's output and, per row,
M = diag(1 / sigma^2) for a Gaussian (plus 2 I on log_std, no cross terms) or
M = diag(p) - p p^T for a categorical policy: F v is one Jacobian-vector
product, M, and one backward pass, all at one shared forward pass.

Adam is torch's fused kernel (``torch.optim.Adam(fused=True)``'s) over the flat vector:

    m = b1 m + (1 - b1) g,   v = b2 v + (1 - b2) g^2,
    theta -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn
from torch.distributions import Categorical, Independent, Normal

from surprise_lib.policies import CategoricalPolicy, GaussianPolicy, ValueFunction

#: One layer: the Linear modules whose outputs it stacks, and its activation.
Layer = tuple[list[nn.Linear], str | None]

_ACTIVATIONS = {nn.Tanh: "tanh", nn.ReLU: "relu"}
_LOG_2PI = math.log(2 * math.pi)
_PLAIN_ADAM = ("amsgrad", "maximize", "differentiable", "decoupled_weight_decay", "weight_decay")


def mlp_layers(net: nn.Module) -> list[Layer] | None:
    """The layers of an ``nn.Sequential`` of biased Linear modules, each followed
    by at most one Tanh or ReLU; None for anything else."""
    if type(net) is not nn.Sequential:
        return None
    layers: list[Layer] = []
    for module in net:
        if type(module) is nn.Linear and module.bias is not None:
            layers.append(([module], None))
        elif type(module) in _ACTIVATIONS and layers and layers[-1][1] is None:
            layers[-1] = (layers[-1][0], _ACTIVATIONS[type(module)])
        else:
            return None
    return layers


def adam_compatible(optimizer: Any, params: Sequence[torch.Tensor]) -> bool:
    """Whether ``optimizer`` is a plain ``torch.optim.Adam`` (no weight decay, amsgrad,
    ...) over exactly ``params``, float32 on the CPU under a float32 default dtype (so
    step counters are float32 too), with no state yet or one step count for all."""
    if type(optimizer) is not torch.optim.Adam or len(optimizer.param_groups) != 1:
        return False
    group = optimizer.param_groups[0]
    same = sorted(map(id, group["params"])) == sorted(map(id, params))
    numbers = all(type(x) in (float, int) for x in (group["lr"], *group["betas"], group["eps"]))
    if not (same and numbers and not any(group.get(k) for k in _PLAIN_ADAM)):
        return False
    floats = all(p.dtype == torch.float32 and p.device.type == "cpu" for p in params)
    if not floats or torch.get_default_dtype() != torch.float32:
        return False
    states, keys = [optimizer.state.get(p) for p in params], {"step", "exp_avg", "exp_avg_sq"}
    if not any(states):
        return True
    complete = all(s and set(s) == keys for s in states)
    return complete and len({float(s["step"]) for s in states}) == 1


#: One layer's buffers, first n rows: activations h, f'(a), backward deltas and
#: forward tangents (numpy arrays; torch views ``_t`` for the matrix products).
_Rows = NamedTuple(
    "_Rows",
    [(n, np.ndarray) for n in ("h", "h_t", "fprime", "delta", "delta_t", "tangent", "tangent_t")],
)


class FlatMLP:
    """An MLP's parameters (plus ``extras``, e.g. a log-std) as one flat vector.

    Args:
        layers: from :func:`mlp_layers`; a layer may stack several Linear modules
            reading the same input (the dynamics model's two heads).
        extras: further parameters, last in the flat vector.
        rows: the most rows one forward pass will see (buffers are preallocated).
        optimizer: a ``torch.optim.Adam`` over exactly these parameters
            (:func:`adam_compatible`), or None for no :meth:`step`.

    As a context manager it writes back on exit (:meth:`store`).
    """

    def __init__(self, layers: list[Layer], extras=(), rows: int = 1, optimizer=None) -> None:
        self.activations = [act for _, act in layers]
        self.params: list[torch.Tensor] = []
        self._shapes = []  # per layer: (start of W in the flat vector, out, in)
        for modules, _ in layers:
            out, start = sum(m.out_features for m in modules), sum(p.numel() for p in self.params)
            self._shapes.append((start, out, modules[0].in_features))
            self.params += [m.weight for m in modules] + [m.bias for m in modules]
        self.params += list(extras)
        ends = np.cumsum([p.numel() for p in self.params]).tolist()
        self._spans = {id(p): (e - p.numel(), e) for p, e in zip(self.params, ends, strict=True)}
        self.theta, self.grad = np.zeros(ends[-1], np.float32), np.zeros(ends[-1], np.float32)
        self._theta_t, self._grad_t = torch.from_numpy(self.theta), torch.from_numpy(self.grad)
        for p in self.params:
            self._span(self.theta, p)[...] = p.detach().numpy()
        self.W, self.b = self.views(self._theta_t)
        self._gW, self._gb = self.views(self._grad_t)
        self.extras = [self._span(self.theta, p) for p in extras]
        self.extra_grads = [self._span(self.grad, p) for p in extras]
        self._buffers = [np.zeros((4, rows, out), np.float32) for _, out, _ in self._shapes]
        self._by_rows: dict[int, list[_Rows]] = {}
        self.optimizer, self.steps = optimizer, 0
        if optimizer is not None:
            group = optimizer.param_groups[0]
            (beta1, beta2), eps = group["betas"], group["eps"]
            self._hyper = dict(lr=group["lr"], beta1=beta1, beta2=beta2, eps=eps, weight_decay=0.0)
            self._exp_avg, self._exp_avg_sq = torch.zeros(ends[-1]), torch.zeros(ends[-1])
            self._step = torch.zeros(())
            for p in self.params:
                if state := optimizer.state.get(p):
                    self._span(self._exp_avg, p).copy_(state["exp_avg"])
                    self._span(self._exp_avg_sq, p).copy_(state["exp_avg_sq"])
                    self._step.fill_(float(state["step"]))

    def _span(self, flat: Any, p: torch.Tensor) -> Any:
        start, end = self._spans[id(p)]
        return flat[start:end].reshape(p.shape)

    def _rows(self, n: int) -> list[_Rows]:
        if n not in self._by_rows:
            self._by_rows[n] = [
                _Rows(h[:n], torch.from_numpy(h[:n]), f[:n], d[:n], torch.from_numpy(d[:n]),
                      t[:n], torch.from_numpy(t[:n]))
                for h, f, d, t in self._buffers
            ]  # fmt: skip
        return self._by_rows[n]

    def views(self, flat: torch.Tensor) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Each layer's (out, in) weight and (out,) bias inside a flat vector."""
        weights = [flat[w : w + o * i].view(o, i) for w, o, i in self._shapes]
        return weights, [flat[w + o * i : w + o * i + o] for w, o, i in self._shapes]

    def forward(self, x: torch.Tensor, derivatives: bool = True) -> np.ndarray:
        """The output (n, out) for inputs x (n, in); keeps what backward and jvp need
        (f' only if ``derivatives``)."""
        self._x, self._n, h = x, len(x), x
        for k, rows in enumerate(self._rows(len(x))):
            torch.addmm(self.b[k], h, self.W[k].t(), out=rows.h_t)
            act = self.activations[k]
            if act == "tanh":
                np.tanh(rows.h, out=rows.h)
                if derivatives:
                    np.multiply(rows.h, rows.h, out=rows.fprime)
                    np.subtract(1.0, rows.fprime, out=rows.fprime)
            elif act == "relu":
                np.maximum(rows.h, 0.0, out=rows.h)
                if derivatives:
                    np.greater(rows.h, 0.0, out=rows.fprime)
            h = rows.h_t
        return rows.h

    def backward(self, d_out: np.ndarray) -> None:
        """Gradient of the layers' parameters into ``grad`` given dL/d output (n, out)
        at the last forward pass (``extra_grads`` are the caller's)."""
        rows = self._rows(self._n)
        if self.activations[-1]:  # an activation after the last layer too
            d_out = d_out * rows[-1].fprime
        delta = torch.from_numpy(d_out)
        for k in range(len(rows) - 1, -1, -1):
            torch.mm(delta.t(), rows[k - 1].h_t if k else self._x, out=self._gW[k])
            torch.sum(delta, 0, out=self._gb[k])
            if k == 0:
                break
            torch.mm(delta, self.W[k], out=rows[k - 1].delta_t)
            if self.activations[k - 1]:
                np.multiply(rows[k - 1].delta, rows[k - 1].fprime, out=rows[k - 1].delta)
            delta = rows[k - 1].delta_t

    def jvp(self, v: torch.Tensor) -> np.ndarray:
        """The output's derivative (n, out) along the flat parameter direction ``v``,
        at the last forward pass."""
        rows, (weights, biases), dh = self._rows(self._n), self.views(v), None
        for k, act in enumerate(self.activations):
            h_prev = rows[k - 1].h_t if k else self._x
            torch.addmm(biases[k], h_prev, weights[k].t(), out=rows[k].tangent_t)
            if dh is not None:
                rows[k].tangent_t.addmm_(dh, self.W[k].t())
            if act:
                np.multiply(rows[k].tangent, rows[k].fprime, out=rows[k].tangent)
            dh = rows[k].tangent_t
        return rows[-1].tangent

    def step(self) -> None:
        """One Adam step on ``grad`` (torch's fused kernel, over the flat vector)."""
        self._step += 1
        vectors = [self._theta_t], [self._grad_t], [self._exp_avg], [self._exp_avg_sq]
        torch._fused_adam_(*vectors, [], [self._step], amsgrad=False, maximize=False, **self._hyper)
        self.steps += 1

    def __enter__(self) -> FlatMLP:
        return self

    def __exit__(self, *exc: object) -> None:
        self.store()

    def store(self) -> None:
        """Weights back into the torch parameters; after Adam steps also the last
        gradient (as ``p.grad``) and Adam's state, created as torch creates it."""
        with torch.no_grad():
            for p in self.params:
                p.copy_(self._span(self._theta_t, p))
        if self.optimizer is None or self.steps == 0:
            return
        # In the optimizer's order, as torch fills its state.
        for p in self.optimizer.param_groups[0]["params"]:
            state = self.optimizer.state[p]
            if not state:  # torch's lazy initialisation
                state["step"] = torch.zeros(())  # float32, the default dtype here
                state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
            state["step"].fill_(self._step.item())
            state["exp_avg"].copy_(self._span(self._exp_avg, p))
            state["exp_avg_sq"].copy_(self._span(self._exp_avg_sq, p))
            p.grad = self._span(self._grad_t, p).clone()


def network(
    module: nn.Module, rows: int, optimizer: Any, batch: Sequence[torch.Tensor]
) -> FlatMLP | None:
    """The :class:`FlatMLP` of a ``ValueFunction``, ``GaussianPolicy`` or
    ``CategoricalPolicy`` (exactly these types) with ``optimizer``'s Adam state
    (``optimizer`` None: no Adam), for forward passes of up to ``rows`` rows.

    None (the caller then takes the autograd path) for any other module, an
    optimizer it cannot mirror, or a batch (obs first) that is not CPU float32
    or integer tensors without gradient.
    """
    kind = type(module)
    net = {ValueFunction: "net", GaussianPolicy: "mean_net", CategoricalPolicy: "logits_net"}
    layers = mlp_layers(getattr(module, net[kind])) if kind in net else None
    if not layers or batch[0].ndim != 2 or batch[0].shape[1] != layers[0][0][0].in_features:
        return None
    extras = [module.log_std] if kind is GaussianPolicy else []
    params = [p for modules, _ in layers for m in modules for p in (m.weight, m.bias)] + extras
    usable = all(t.device.type == "cpu" and not t.requires_grad for t in batch)
    usable &= all(t.dtype == torch.float32 or not t.is_floating_point() for t in batch)
    usable &= all(p.dtype == torch.float32 and p.requires_grad for p in params)
    if not usable or len(params) != len(list(module.parameters())):
        return None
    if optimizer is not None and not adam_compatible(optimizer, params):
        return None
    return FlatMLP(layers, extras, rows, optimizer)


def policy_head(policy: nn.Module, net: FlatMLP, act: torch.Tensor) -> Any:
    """``policy``'s :class:`GaussianHead` or :class:`CategoricalHead` on ``net``'s
    output; None unless ``act`` is (N, act_dim) floats or (N,) indices."""
    if isinstance(policy, GaussianPolicy):
        ok = act.ndim == 2 and act.shape[1] == policy.act_dim and act.is_floating_point()
        return GaussianHead(net) if ok else None
    return CategoricalHead() if act.ndim == 1 else None


class GaussianHead:
    """pi(a|s) = N(mu(s), diag(sigma^2)): mu the output, log sigma ``net.extras[0]``."""

    def __init__(self, net: FlatMLP) -> None:
        self.log_std, self.log_std_grad = net.extras[0], net.extra_grads[0]

    def log_prob(self, mean: np.ndarray, act: np.ndarray) -> np.ndarray:
        """(n,) log pi(act | s) for the means (n, D); keeps z for :meth:`backward`."""
        self._std = np.exp(self.log_std)
        self._z = (act - mean) / self._std
        constant = self.log_std.sum() + 0.5 * len(self._std) * _LOG_2PI
        return -0.5 * (self._z * self._z).sum(1) - constant

    def backward(self, w: np.ndarray) -> np.ndarray:
        """dL/dmu (n, D) for w = dL/dlog pi (n,); dL/dlog_std into the net's gradient."""
        self.log_std_grad[...] = w @ (self._z * self._z - 1)
        return (w[:, None] * self._z) / self._std

    def metric(self, d_mean: np.ndarray, v: torch.Tensor) -> np.ndarray:
        """M d_mean, M = diag(1/sigma^2); the Fisher's log-std block 2 v into the gradient."""
        self.log_std_grad[...] = 2 * v[-len(self._std) :].numpy()
        return d_mean / (self._std * self._std)

    def distribution(self, mean: np.ndarray) -> Independent:
        """The policy's torch distribution at these means (copied) and the current sigma."""
        std = torch.from_numpy(np.exp(self.log_std))
        normal = Normal(torch.tensor(mean), std, validate_args=False)
        return Independent(normal, 1, validate_args=False)


class CategoricalHead:
    """pi(a|s) = softmax(l(s)): the output holds the logits."""

    def log_prob(self, logits: np.ndarray, act: np.ndarray) -> np.ndarray:
        """(n,) log pi(act | s); keeps the probabilities for :meth:`backward`."""
        self._rows, self._act = np.arange(len(logits)), act.astype(np.int64)
        shifted = logits - logits.max(1, keepdims=True)
        log_p = shifted - np.log(np.exp(shifted).sum(1, keepdims=True))
        self._p = np.exp(log_p)
        return log_p[self._rows, self._act]

    def backward(self, w: np.ndarray) -> np.ndarray:
        d = self._p * -w[:, None]
        d[self._rows, self._act] += w
        return d

    def metric(self, d_logits: np.ndarray, v: torch.Tensor) -> np.ndarray:
        """(diag(p) - p p^T) d_logits per row."""
        return self._p * (d_logits - (self._p * d_logits).sum(1, keepdims=True))

    def distribution(self, logits: np.ndarray) -> Categorical:
        """The policy's torch distribution at these logits (copied)."""
        return Categorical(logits=torch.tensor(logits), validate_args=False)


def mse(out: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray]:
    """mean (out - target)^2 for out (n, 1), target (n,); and dL/dout."""
    error = out[:, 0] - target
    return float(error @ error) / len(error), (2 / len(error) * error)[:, None]


def clipped_surrogate(
    log_p: np.ndarray, old_log_p: np.ndarray, adv: np.ndarray, clip: float
) -> tuple[float, np.ndarray]:
    """PPO's mean min(rho A, clip(rho) A) and w = dL/dlog pi of L = -that."""
    ratio = np.exp(log_p - old_log_p)
    plain, clipped = ratio * adv, np.clip(ratio, 1 - clip, 1 + clip) * adv
    inside = ((ratio >= 1 - clip) & (ratio <= 1 + clip)).astype(np.float32)
    share = np.where(plain < clipped, 1.0, np.where(plain > clipped, inside, 0.5 + 0.5 * inside))
    w = (-(1 / len(ratio)) * ratio * adv * share).astype(np.float32)
    return float(np.minimum(plain, clipped).mean()), w


def dynamics_nll(
    out: np.ndarray, target: np.ndarray, low: np.ndarray, high: np.ndarray
) -> tuple[float, np.ndarray]:
    """Mean Gaussian NLL of target (n, D) under out = [mean | raw log-variance]
    (n, 2D), the raw part soft-clamped into (low, high); and dL/dout."""
    n, d = target.shape
    mean, upper = out[:, :d], high - out[:, d:]
    soft_upper = np.logaddexp(0.0, upper)
    inner = high - soft_upper - low
    soft_inner = np.logaddexp(0.0, inner)
    log_var = low + soft_inner
    r = target - mean
    inv_var = np.exp(-log_var)
    r2 = r * r * inv_var
    d_out = np.empty_like(out)
    d_out[:, :d] = -r * inv_var / n
    # sigmoid(x) = exp(x - softplus(x)), with the softplus values of the forward pass.
    d_out[:, d:] = (1 - r2) / (2 * n) * np.exp(inner - soft_inner + upper - soft_upper)
    return 0.5 * float((r2 + log_var).sum()) / n + 0.5 * d * _LOG_2PI, d_out
