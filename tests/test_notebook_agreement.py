"""The simplified functions that chapters 2 and 3 write out by hand agree with
the library's versions.

Each chapter tags the cells holding such functions with ``simplified``. This
test runs exactly those cells (no other cell of the notebook) and compares
what they define with `surprise_lib`.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from notebook_cells import simplified

from surprise_lib.learning import surprise
from surprise_lib.learning.dynamics import (
    BOOK_MODEL,
    DynamicsSettings,
    GaussianDynamics,
    gaussian_nll,
    soft_clamp,
)

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def chapter2():
    return simplified("02_dynamics.ipynb")


@pytest.fixture(scope="module")
def chapter3():
    return simplified("03_surprise.ipynb")


def test_chapter2_model_and_fit_by_hand_match_the_library(chapter2):
    g = torch.Generator().manual_seed(3)
    obs, act, next_obs = torch.randn(150, 2, generator=g), torch.rand(150, 1), torch.randn(150, 2)
    library = GaussianDynamics(2, 1, hidden_sizes=(64, 64, 64), seed=7)
    by_hand = chapter2["GaussianByHand"](2, 1)
    by_hand.load_state_dict(library.state_dict(), strict=False)
    hand = chapter2["fit_by_hand"](by_hand, obs, act, next_obs, n_steps=30)
    assert np.allclose(hand, library.fit(obs, act, next_obs, n_steps=30), atol=1e-5)
    for a, b in zip(by_hand.parameters(), library.parameters(), strict=True):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=0)
    mean, log_var = by_hand(obs, act)
    torch.testing.assert_close(mean, library(obs, act).mean, atol=1e-6, rtol=0)
    other = GaussianDynamics(2, 1, hidden_sizes=(64, 64, 64), seed=8)  # the check can fail
    assert not torch.allclose(mean, other(obs, act).mean, atol=1e-3)


def test_chapter2_nll_by_hand_matches_library(chapter2):
    """nll_by_hand equals gaussian_nll on random inputs (rel. 1e-5)."""
    g = torch.Generator().manual_seed(0)
    mean, log_var, target = (torch.randn(200, 3, generator=g) * 2 for _ in range(3))
    torch.testing.assert_close(
        chapter2["nll_by_hand"](mean, log_var, target),
        gaussian_nll(mean, log_var, target),
        rtol=1e-5,
        atol=1e-5,
    )


def test_chapter2_soft_bound_matches_library(chapter2):
    """soft_bound equals soft_clamp for outputs far below, inside and far above the bounds."""
    raw = torch.linspace(-50, 50, 1001, dtype=torch.float64)
    for low, high in [(-10.0, 0.5), (-2.0, 2.0)]:
        torch.testing.assert_close(
            chapter2["soft_bound"](raw, low, high), soft_clamp(raw, low, high), rtol=0, atol=0
        )


def test_chapter3_kl_by_hand_matches_library(chapter3):
    """kl_by_hand on two models' means and stds equals student_surprise (rel. 1e-5)."""
    g = torch.Generator().manual_seed(1)
    obs = torch.randn(300, 2, generator=g)
    act = torch.rand(300, 1, generator=g) * 2 - 1
    models = []
    # The sharp model (the chapter's maps) and the authors' one with its variance floor.
    for seed, scale, settings in [(0, 0.1, BOOK_MODEL), (1, 0.4, DynamicsSettings())]:
        m = GaussianDynamics(2, 1, (16, 16), seed=seed, settings=replace(settings, lr=1e-3))
        m.fit(obs, act, obs + scale * act + 0.05 * torch.randn(300, 2, generator=g), n_steps=20)
        models.append(m)
    teacher, student = models
    with torch.no_grad():
        p, q = teacher(obs, act), student(obs, act)
    torch.testing.assert_close(
        chapter3["kl_by_hand"](p.mean, p.stddev, q.mean, q.stddev),
        surprise.student_surprise(teacher, student, obs, act),
        rtol=1e-5,
        atol=1e-6,
    )


@pytest.mark.parametrize(
    ("eta0", "rewards"),
    [(0.01, np.zeros(10)), (0.01, np.r_[np.full(20, 100.0), np.zeros(980)]), (0.05, [3.0, 5.0])],
)
def test_chapter3_eta_by_hand_matches_library(chapter3, eta0, rewards):
    """eta_by_hand equals surprise_weight (rel. 1e-12)."""
    assert chapter3["eta_by_hand"](eta0, rewards) == pytest.approx(
        surprise.surprise_weight(eta0, rewards), rel=1e-12
    )
