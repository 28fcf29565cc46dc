"""The simplified TRPO pieces that chapter 4 writes out by hand agree with the
engine's `surprise_lib.learning.trpo` (for a stack of one policy).

Chapter 4 tags the cells holding ``gae_by_hand``, ``make_fisher_vector``,
``cg_by_hand`` and ``trpo_step_by_hand`` with ``simplified``; this test runs
exactly those cells and compares what they define with the library. Chapter 5
uses the library as it is and writes no simplified versions.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import pytest
import torch
from notebook_cells import simplified
from torch.distributions import kl_divergence
from torch.func import functional_call
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from surprise_lib.learning import trpo
from surprise_lib.learning.policies import CategoricalPolicy, GaussianPolicy
from surprise_lib.learning.stacked import StackedPolicy
from surprise_lib.learning.trpo import TRPOSettings
from surprise_lib.learning.values import centre, gae

torch.set_num_threads(1)

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"


@pytest.fixture(scope="module")
def chapter4() -> dict:
    """Run the cells of chapter 4 tagged `simplified` and return what they define."""
    namespace = simplified(
        "04_trpo.ipynb",
        kl_divergence=kl_divergence,
        parameters_to_vector=parameters_to_vector,
        vector_to_parameters=vector_to_parameters,
    )
    for name in ("gae_by_hand", "make_fisher_vector", "cg_by_hand", "trpo_step_by_hand"):
        assert name in namespace, f"chapter 4's simplified cells no longer define {name}"
    return namespace


def tiny_policies() -> list[torch.nn.Module]:
    torch.manual_seed(0)
    return [
        CategoricalPolicy(4, 2, hidden_sizes=(8,)).double(),
        GaussianPolicy(3, 2, hidden_sizes=(8,)).double(),
    ]


def batch_for(policy: torch.nn.Module, n: int = 300) -> tuple[torch.Tensor, ...]:
    """Random states, actions drawn from the policy, and centred random advantages."""
    g = torch.Generator().manual_seed(1)
    obs = torch.randn(n, policy.obs_dim, generator=g, dtype=torch.float64)
    with torch.no_grad():
        act = policy(obs).sample()
    adv = centre(torch.randn(n, generator=g, dtype=torch.float64))
    return obs, act, adv


@pytest.mark.parametrize(("gamma", "lam"), [(0.99, 0.98), (0.9, 0.5), (1.0, 1.0)])
def test_gae_by_hand_matches_library(chapter4, gamma, lam):
    """Column by column, gae_by_hand equals learning.gae with terminations and cut-offs."""
    g = torch.Generator().manual_seed(2)
    t, n = 60, 3
    rewards = torch.randn(t, n, generator=g, dtype=torch.float64)
    values = torch.randn(t, n, generator=g, dtype=torch.float64)
    next_values = torch.randn(t, n, generator=g, dtype=torch.float64)
    terminated = torch.rand(t, n, generator=g) < 0.05
    done = terminated | (torch.rand(t, n, generator=g) < 0.05)
    expected, _ = gae(rewards, values, next_values, terminated, done, gamma=gamma, gae_lambda=lam)
    by_hand = torch.stack(
        [
            chapter4["gae_by_hand"](
                rewards[:, i],
                values[:, i],
                next_values[:, i],
                terminated[:, i],
                done[:, i],
                gamma,
                lam,
            )  # fmt: skip
            for i in range(n)
        ],
        dim=1,
    )
    torch.testing.assert_close(by_hand, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("iterations", [1, 5, 12, 40])
def test_cg_by_hand_matches_library(chapter4, iterations):
    """cg_by_hand equals the engine's trpo.conjugate_gradients (one member) on a random
    SPD system."""
    g = torch.Generator().manual_seed(3)
    m = torch.randn(12, 12, generator=g, dtype=torch.float64)
    a = m @ m.T + 0.1 * torch.eye(12, dtype=torch.float64)
    b = torch.randn(12, generator=g, dtype=torch.float64)
    expected = trpo.conjugate_gradients(lambda v: v @ a.T, b[None], iterations)[0]
    by_hand = chapter4["cg_by_hand"](lambda v: a @ v, b, iterations)
    if iterations < 12:  # the same iterates, to rounding
        torch.testing.assert_close(by_hand, expected, rtol=1e-12, atol=1e-12)
    else:  # both exact (to rounding) after n iterations; the rounding of the
        # iterations beyond n depends on the order of each dot product's sum
        for x in (by_hand, expected):
            torch.testing.assert_close(x, torch.linalg.solve(a, b), rtol=1e-8, atol=1e-8)


@pytest.mark.parametrize("index", [0, 1], ids=["categorical", "gaussian"])
def test_fisher_vector_matches_hessian_of_kl(chapter4, index):
    """make_fisher_vector's products equal (Hessian of the mean KL + damping) @ v."""
    policy = tiny_policies()[index]
    obs, _, _ = batch_for(policy, n=100)
    with torch.no_grad():
        old = policy(obs)
    shapes = {name: p.shape for name, p in policy.named_parameters()}

    def mean_kl_at(flat: torch.Tensor) -> torch.Tensor:
        params, offset = {}, 0
        for name, shape in shapes.items():
            params[name] = flat[offset : offset + math.prod(shape)].view(shape)
            offset += math.prod(shape)
        return kl_divergence(old, functional_call(policy, params, (obs,))).mean()

    theta = parameters_to_vector(policy.parameters()).detach()
    fisher = torch.autograd.functional.hessian(mean_kl_at, theta)
    damping = 1e-3
    fisher_vector = chapter4["make_fisher_vector"](policy, obs, damping)
    v = torch.randn(len(theta), generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    torch.testing.assert_close(fisher_vector(v), fisher @ v + damping * v, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("index", [0, 1], ids=["categorical", "gaussian"])
@pytest.mark.parametrize(("max_kl", "damping"), [(0.01, 1e-5), (0.001, 1e-5), (0.01, 0.1)])
def test_trpo_step_by_hand_matches_library(chapter4, index, max_kl, damping):
    """trpo_step_by_hand and the engine's trpo.trpo_steps (a stack of one) make the same
    update of the same policy. The two compute the same Fisher products in another
    order, and conjugate gradient magnifies those last-digit differences along the
    directions of F that the damping barely lifts: with sb3's damping of 0.1 the
    steps agree to 1e-8 of their length (float64), with garage's 1e-5 on these
    random tiny policies only to 1e-2 (measured: up to 4e-3 in the KL)."""
    policy = tiny_policies()[index]
    obs, act, adv = batch_for(policy)
    start = parameters_to_vector(policy.parameters()).detach().clone()
    mine, theirs = copy.deepcopy(policy), copy.deepcopy(policy)
    result = chapter4["trpo_step_by_hand"](mine, obs, act, adv, max_kl=max_kl, damping=damping)
    settings = TRPOSettings(max_kl=max_kl, cg_damping=damping)
    stack = StackedPolicy([theirs])
    stats = trpo.trpo_steps(stack, obs[None], act[None], adv[None], settings)
    stack.write_member(0, theirs)
    assert bool(stats.accepted[0]) == (result is not None)
    step_mine = parameters_to_vector(mine.parameters()) - start
    step_theirs = parameters_to_vector(theirs.parameters()) - start
    if result is not None:
        backtracks, kl = result
        assert backtracks == int(stats.backtracks[0])
        tolerance = 1e-8 if damping >= 0.1 else 1e-2
        assert kl == pytest.approx(stats.kl[0].item(), rel=tolerance)
        assert (step_mine - step_theirs).norm() <= tolerance * step_mine.norm()
    else:
        assert step_mine.abs().max() == 0 and step_theirs.abs().max() == 0
