"""The engine's gradients taken by hand, against autograd and torch.func."""

from __future__ import annotations

import ctypes
import json
import subprocess
import sys

import pytest
import torch
from torch import nn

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


# Run in a fresh process, so that no earlier test's heap layout counts. It
# reads glibc's own statistics (``mallinfo2``) around two patterns: 20 MB of
# 100 KB blocks freed last first, which leaves the heap's top free (is it given
# back to the system?), and five 16 MB tensors, larger than any activation
# batch and below the tuned threshold (are they mmapped?).
HEAP_PROBE = """
import ctypes, json, sys
import torch
from surprise_lib.core import allocator

class Mallinfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in (
        "arena ordblks smblks hblks hblkhd usmblks fsmblks uordblks fordblks keepcost"
    ).split()]

libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = Mallinfo2
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, (ctypes.c_size_t,)
libc.free.argtypes = (ctypes.c_void_p,)
if sys.argv[1] == "tuned" and not allocator.reuse_freed_memory():
    sys.exit(3)
blocks = [libc.malloc(100 << 10) for _ in range(200)]
alive = libc.mallinfo2()
for block in reversed(blocks):
    libc.free(block)
returned = alive.arena - libc.mallinfo2().arena
before = libc.mallinfo2()
tensors = [torch.ones(4 << 20) for _ in range(5)]
mapped = libc.mallinfo2().hblkhd - before.hblkhd
print(json.dumps({"returned": returned, "mapped": mapped}))
"""


def heap_use(mode: str) -> dict[str, int]:
    """Bytes the probe saw go back to the system, and bytes mmapped."""
    done = subprocess.run([sys.executable, "-c", HEAP_PROBE, mode], capture_output=True, text=True)
    if done.returncode == 3:
        pytest.skip("the C library is not glibc")
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def test_freed_memory_stays_in_the_heap_for_the_next_tensor():
    try:
        ctypes.CDLL("libc.so.6").mallinfo2  # noqa: B018 (glibc 2.33 and later)
    except (OSError, AttributeError):
        pytest.skip("the C library is not glibc 2.33 or later")
    # Untuned, glibc gives the freed top of the heap back to the system and
    # maps large tensors with mmap, so the next tensors start on fresh pages
    # (a page fault per 4 KB): the probe sees both, so it can tell.
    untuned = heap_use("untuned")
    assert untuned["returned"] >= 10 << 20 and untuned["mapped"] >= 16 << 20
    # Tuned, freed memory stays in the process and large tensors reuse it.
    assert heap_use("tuned") == {"returned": 0, "mapped": 0}
