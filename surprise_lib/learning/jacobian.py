"""A stacked tanh MLP linearised at a batch of inputs: ``J v`` and ``J^T u`` by hand.

TRPO's conjugate gradient multiplies by the Fisher matrix ``J^T H J`` ten
times per update, always at the same inputs and the same weights. Forward-
and reverse-mode differentiation (``torch.func.jvp`` and ``vjp``) would run
the network's forward pass again inside every product and pay autograd's
bookkeeping for each of its operations. Here the forward pass runs once: its
hidden activations ``h_l`` and their slopes ``1 - h_l^2`` are kept, and then
each product is only the matrix products that the chain rule leaves,

- ``J v`` (the tangent pass): ``dz_l = h_{l-1} dW_l^T + db_l + dh_{l-1} W_l^T``
  with ``dh_l = (1 - h_l^2) * dz_l``, two ``baddbmm`` per layer;
- ``J^T u`` (the cotangent pass): ``dW_l = u_l^T h_{l-1}``, ``db_l = sum_n u_l``
  and ``u_{l-1} = (u_l W_l) * (1 - h_{l-1}^2)``, two ``bmm`` per layer (the
  first by :func:`~surprise_lib.learning.stacked.weight_grad`).

Every member's numbers stay in its own slice of each (M, ...) tensor, as in
:mod:`surprise_lib.learning.stacked`, so a member's products do not depend on
its batch-mates, bit for bit, once the batch holds two or more members.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from surprise_lib.learning.stacked import StackedMLP, stacked_linear, tanh, weight_grad


class LinearisedMLP:
    """``net``'s Jacobian with respect to its weights at the inputs ``x``.

    Args:
        net: a stacked MLP with tanh between its layers and none after the
            last (the policies' and value functions' shape).
        x: its inputs, (M, N, in).
        hidden: the hidden layers' activations at ``x``, if a forward pass
            has already recorded them (:meth:`StackedMLP.forward`'s
            ``record``); they are computed here otherwise.
    """

    def __init__(
        self, net: StackedMLP, x: torch.Tensor, hidden: Sequence[torch.Tensor] | None = None
    ) -> None:
        if net.activation is not tanh or net.activate_last:
            raise ValueError("LinearisedMLP takes tanh MLPs with a linear last layer")
        self.weights = [w.detach() for w in net.weights]
        if hidden is None:
            hidden = []
            with torch.no_grad():
                net(x, record=hidden)
        if len(hidden) != len(self.weights) - 1:
            raise ValueError(
                f"{len(self.weights) - 1} hidden layers' activations are needed, got {len(hidden)}"
            )
        hidden = [h.detach() for h in hidden]
        self.inputs = [x.detach(), *hidden]
        self.slopes = [1 - h * h for h in hidden]

    def jvp(
        self, d_weights: Sequence[torch.Tensor], d_biases: Sequence[torch.Tensor]
    ) -> torch.Tensor:
        """The output's change (M, N, out) for the weights' and biases' changes
        (each stacked like the parameter)."""
        tangent = None
        layers = zip(self.inputs, self.weights, d_weights, d_biases, strict=True)
        for i, (x, w, dw, db) in enumerate(layers):
            z = stacked_linear(x, dw, db)
            if tangent is not None:
                z.baddbmm_(tangent, w.transpose(1, 2))
            tangent = z.mul_(self.slopes[i]) if i < len(self.slopes) else z
        return tangent

    def vjp(self, u: torch.Tensor) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """``J^T u`` for an output cotangent ``u`` (M, N, out): the gradients of
        ``sum(u * output)`` with respect to each layer's weights and biases."""
        d_weights, d_biases = [], []
        for i in range(len(self.weights) - 1, -1, -1):
            d_weights.append(weight_grad(u, self.inputs[i]))
            d_biases.append(u.sum(dim=1))
            if i > 0:
                u = torch.bmm(u, self.weights[i]).mul_(self.slopes[i - 1])
        return d_weights[::-1], d_biases[::-1]
