"""The functions that chapters 6 and 7 write out by hand agree with the library's.

Each chapter tags the cells holding them with ``simplified``; this test runs
exactly those cells and compares what they define with `surprise_lib`:
chapter 6's imitation loss and cloning loop with `surprise_lib.learning.bc`'s, chapter
7's epoch with the engine's `BatchLoop.epoch`.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from notebook_cells import simplified

from surprise_lib.engine.teaching import BatchLoop, TeachingConfig
from surprise_lib.learning.bc import CloneSettings, clone_students, imitation_loss
from surprise_lib.learning.policies import GaussianPolicy
from surprise_lib.learning.stacked import MemberAdam, StackedPolicy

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
    """clone_by_hand and the engine's clone_students (a stack of one) take the same steps
    from the same start (rel. 1e-5: torch's fused Adam rounds otherwise)."""
    obs, act = _data(1, n=203)  # not a multiple of the 16 minibatches
    torch.manual_seed(1)
    a = GaussianPolicy(3, 2, hidden_sizes=(16, 16))
    b = copy.deepcopy(a)
    losses_a = chapter6["clone_by_hand"](
        a, torch.optim.Adam(a.parameters(), lr=1e-3), obs, act,
        minibatches=16, epochs=3, generator=torch.Generator().manual_seed(2),
    )  # fmt: skip
    stack = StackedPolicy([b])
    losses_b = clone_students(
        stack, MemberAdam(stack.parameters(), lr=1e-3), obs[None], act[None],
        CloneSettings(minibatches_per_epoch=16, passes=3), [torch.Generator().manual_seed(2)],
    )[0].tolist()  # fmt: skip
    stack.write_member(0, b)
    assert len(losses_a) == len(losses_b)
    np.testing.assert_allclose(losses_a, losses_b, rtol=1e-5)
    for p, q in zip(a.parameters(), b.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("experiment", ["mountaincar-power", "cartpole-xlimit"])
def test_chapter7_epoch_by_hand_matches_library(chapter7, experiment):
    """Two epochs by hand leave a BatchLoop of one run exactly where the engine's
    epochs do: every weight, buffer and Adam moment equal (tolerance zero)."""
    cfg = TeachingConfig(experiment=experiment, method="ours", seed=3, batch_size=500)
    by_hand = BatchLoop([cfg], ballast=False)
    pieces = [chapter7["epoch_by_hand"](by_hand) for _ in range(2)]
    library = BatchLoop([cfg], ballast=False)
    rows = [library.epoch()[0] for _ in range(2)]
    for name in ("teacher", "value_fn", "student", "teacher_model", "student_model"):
        a, b = getattr(by_hand, name), getattr(library, name)
        tensors_a = [*a.parameters(), *a.buffers()]
        tensors_b = [*b.parameters(), *b.buffers()]
        for p, q in zip(tensors_a, tensors_b, strict=True):
            assert torch.equal(p, q), name
    for name in ("value_optimizer", "bc_optimizer"):
        moments_a = getattr(by_hand, name).state_dict()["state"]
        moments_b = getattr(library, name).state_dict()["state"]
        assert moments_a.keys() == moments_b.keys()
        for k in moments_a:
            for field, value in moments_a[k].items():
                assert torch.equal(torch.as_tensor(value), torch.as_tensor(moments_b[k][field]))
    assert by_hand.eta_student == library.eta_student
    for piece, row in zip(pieces, rows, strict=True):
        assert piece["s_teacher"].mean().item() == row["teacher_surprise"]
        assert piece["intrinsic"].mean().item() == row["intrinsic_reward"]
    assert pieces[0]["s_student"].abs().max().item() == 0.0  # no Student model yet
    assert pieces[1]["s_student"].mean().item() == rows[1]["student_surprise"]


def test_chapter7_epoch_by_hand_check_can_fail(chapter7):
    """The check above catches a by-hand epoch that gets one thing wrong: here
    the Student's weight left at eta0_S instead of recomputed in step 8."""
    cfg = TeachingConfig(experiment="mountaincar-power", method="ours", seed=3, batch_size=500)
    by_hand, library = BatchLoop([cfg], ballast=False), BatchLoop([cfg], ballast=False)
    for _ in range(3):
        chapter7["epoch_by_hand"](by_hand)
        by_hand.eta_student[0] = cfg.eta0_student * 2
        library.epoch()
    differs = [
        not torch.equal(p, q)
        for p, q in zip(by_hand.teacher.parameters(), library.teacher.parameters(), strict=True)
    ]
    assert any(differs)
