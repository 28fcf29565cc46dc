"""The functions that chapters 6 and 7 write out by hand agree with the library's.

Each chapter tags the cells holding them with ``simplified``; this test runs
exactly those cells and compares what they define with `surprise_lib`:
chapter 6's imitation loss and cloning loop with `surprise_lib.bc`, chapter
7's epoch with `TeachingLoop.epoch`.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from notebook_cells import simplified

from surprise_lib.bc import CloneSettings, behaviour_clone, imitation_loss
from surprise_lib.policies import GaussianPolicy
from surprise_lib.teaching import TeachingConfig, TeachingLoop

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def chapter6():
    return simplified("06_behaviour_cloning.ipynb")


@pytest.fixture(scope="module")
def chapter7():
    return simplified("07_balancing_teacher.ipynb")


def _data(seed: int, n: int = 200, act_dim: int = 2):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, 3, generator=g), 1.5 * torch.randn(n, act_dim, generator=g)


def test_chapter6_loss_by_hand_matches_library(chapter6):
    """imitation_loss_by_hand on a Gaussian policy's mean and log-std equals imitation_loss."""
    obs, act = _data(0)
    torch.manual_seed(0)
    policy = GaussianPolicy(3, 2, hidden_sizes=(16, 16), init_std=0.7)
    with torch.no_grad():
        by_hand = chapter6["imitation_loss_by_hand"](policy.mean_net(obs), policy.log_std, act)
        torch.testing.assert_close(by_hand, imitation_loss(policy, obs, act), rtol=1e-6, atol=1e-6)


def test_chapter6_clone_by_hand_matches_library(chapter6):
    """clone_by_hand and behaviour_clone take the same steps from the same start (rel. 1e-5)."""
    obs, act = _data(1, n=203)  # not a multiple of the 16 minibatches
    torch.manual_seed(1)
    a = GaussianPolicy(3, 2, hidden_sizes=(16, 16))
    b = copy.deepcopy(a)
    losses_a = chapter6["clone_by_hand"](
        a, torch.optim.Adam(a.parameters(), lr=1e-3), obs, act,
        minibatches=16, epochs=3, generator=torch.Generator().manual_seed(2),
    )  # fmt: skip
    losses_b = behaviour_clone(
        b, torch.optim.Adam(b.parameters(), lr=1e-3), obs, act,
        CloneSettings(minibatches_per_epoch=16, passes=3), torch.Generator().manual_seed(2),
    )  # fmt: skip
    assert len(losses_a) == len(losses_b)
    np.testing.assert_allclose(losses_a, losses_b, rtol=1e-5)
    for p, q in zip(a.parameters(), b.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("experiment", ["mountaincar-power", "cartpole-xlimit"])
def test_chapter7_epoch_by_hand_matches_library(chapter7, experiment):
    """Two epochs by hand leave a TeachingLoop exactly where TeachingLoop.epoch does."""
    cfg = TeachingConfig(experiment=experiment, method="ours", seed=3, batch_size=500)
    by_hand = TeachingLoop(cfg)
    pieces = [chapter7["epoch_by_hand"](by_hand) for _ in range(2)]
    library = TeachingLoop(cfg)
    rows = [library.epoch() for _ in range(2)]
    for name in ("teacher.policy", "teacher.value_fn", "student", "teacher_model", "student_model"):
        a, b = by_hand, library
        for part in name.split("."):
            a, b = getattr(a, part), getattr(b, part)
        tensors_a = [*a.parameters(), *a.buffers()]
        tensors_b = [*b.parameters(), *b.buffers()]
        for p, q in zip(tensors_a, tensors_b, strict=True):
            assert torch.equal(p, q), name
    assert by_hand.eta_student == library.eta_student
    for piece, row in zip(pieces, rows, strict=True):
        assert piece["s_teacher"].mean().item() == pytest.approx(row["teacher_surprise"], rel=1e-6)
        assert piece["intrinsic"].mean().item() == pytest.approx(row["intrinsic_reward"], rel=1e-6)
    assert pieces[0]["s_student"].abs().max().item() == 0.0  # no Student model yet
    assert pieces[1]["s_student"].mean().item() == pytest.approx(
        rows[1]["student_surprise"], rel=1e-6
    )
