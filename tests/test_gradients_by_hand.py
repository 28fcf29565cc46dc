"""The engine's gradients taken by hand, against autograd and torch.func."""

from __future__ import annotations

import resource

import pytest
import torch
from torch import nn

from surprise_lib.core import allocator
from surprise_lib.learning.jacobian import LinearisedMLP
from surprise_lib.learning.policies import mlp
from surprise_lib.learning.stacked import StackedMLP, stacked_linear, weight_grad


def stacked(sizes, members=3, activation=nn.Tanh) -> StackedMLP:
    torch.manual_seed(0)
    net = StackedMLP([mlp(sizes, activation) for _ in range(members)])
    return net.double()


@pytest.mark.parametrize("sizes", [(3, 8, 8, 2), (5, 16, 1), (2, 4, 6, 4, 3)])
def test_the_tangent_and_cotangent_passes_are_torch_funcs(sizes):
    net = stacked(sizes)
    x = torch.randn(3, 40, sizes[0], dtype=torch.float64)
    params = {name: p.detach() for name, p in net.named_parameters()}
    layers = len(net.weights)

    def forward(weights: dict) -> torch.Tensor:
        # The MLP written out in plain torch (torch.tanh, einsum), for torch.func.
        h = x
        for i in range(layers):
            h = torch.einsum("mni,moi->mno", h, weights[f"weights.{i}"])
            h = h + weights[f"biases.{i}"].unsqueeze(1)
            h = torch.tanh(h) if i < layers - 1 else h
        return h

    tangents = {name: torch.randn_like(p) for name, p in params.items()}
    _, expected_jv = torch.func.jvp(forward, (params,), (tangents,))
    linear = LinearisedMLP(net, x)
    jv = linear.jvp(
        [tangents[f"weights.{i}"] for i in range(layers)],
        [tangents[f"biases.{i}"] for i in range(layers)],
    )
    torch.testing.assert_close(jv, expected_jv)

    u = torch.randn_like(expected_jv)
    _, pullback = torch.func.vjp(forward, params)
    (expected,) = pullback(u)
    d_weights, d_biases = linear.vjp(u)
    for i in range(layers):
        torch.testing.assert_close(d_weights[i], expected[f"weights.{i}"])
        torch.testing.assert_close(d_biases[i], expected[f"biases.{i}"])


def test_recorded_activations_give_the_same_products():
    net = stacked((3, 8, 8, 2))
    x = torch.randn(3, 10, 3, dtype=torch.float64)
    hidden: list[torch.Tensor] = []
    net(x, record=hidden)
    assert len(hidden) == 2
    u = torch.randn(3, 10, 2, dtype=torch.float64)
    recorded = LinearisedMLP(net, x, hidden).vjp(u)
    fresh = LinearisedMLP(net, x).vjp(u)
    for a, b in zip(recorded[0] + recorded[1], fresh[0] + fresh[1], strict=True):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match="2 hidden layers' activations are needed, got 1"):
        LinearisedMLP(net, x, hidden[:1])


def test_only_tanh_networks_with_a_linear_last_layer_are_linearised():
    with pytest.raises(ValueError, match="tanh MLPs"):
        LinearisedMLP(stacked((3, 8, 2), activation=nn.ReLU), torch.zeros(3, 1, 3))


@pytest.mark.parametrize("out_features, in_features", [(1, 128), (128, 2), (16, 16)])
def test_a_layers_weight_gradient_is_autograds(out_features, in_features):
    torch.manual_seed(1)
    x = torch.randn(4, 30, in_features, dtype=torch.float64, requires_grad=True)
    weight = torch.randn(4, out_features, in_features, dtype=torch.float64, requires_grad=True)
    bias = torch.randn(4, out_features, dtype=torch.float64, requires_grad=True)
    grad = torch.randn(4, 30, out_features, dtype=torch.float64)
    plain = torch.baddbmm(bias.unsqueeze(1), x, weight.transpose(1, 2))
    expected = torch.autograd.grad(plain, (x, weight, bias), grad)
    ours = torch.autograd.grad(stacked_linear(x, weight, bias), (x, weight, bias), grad)
    for a, b in zip(ours, expected, strict=True):
        torch.testing.assert_close(a, b)
    assert torch.equal(weight_grad(grad, x.detach()), ours[1])
    assert ours[1].is_contiguous()


def test_freed_memory_is_reused_without_new_page_faults():
    if not allocator.reuse_freed_memory():
        pytest.skip("the C library is not glibc")
    size = 17 * 1000 * 128  # a batch of 16 cart-pole members' activations: 8.7 MB

    def faults_of_five_tensors() -> int:
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        tensors = [torch.ones(size) for _ in range(5)]
        del tensors
        return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before

    for _ in range(3):  # the first rounds touch fresh pages
        faults_of_five_tensors()
    # Five tensors on fresh pages fault 10,625 times (pages of 4 KB); untuned,
    # glibc faulted 8,468 times in every round from the third on.
    assert max(faults_of_five_tensors() for _ in range(3)) < 100
