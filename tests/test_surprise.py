"""Tests of `surprise_lib.learning.surprise`: the Teacher's surprise as an NLL, the
Student's surprise against the closed-form diagonal-Gaussian KL, its
Monte-Carlo estimate, the weights eta and the shaped reward."""

from __future__ import annotations

import copy
import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from surprise_lib.learning import surprise
from surprise_lib.learning.dynamics import BOOK_MODEL, GaussianDynamics

torch.set_num_threads(1)

SMALL = (16, 16)


def kl_by_formula(mu_p, std_p, mu_q, std_q):
    """KL(N(mu_p, diag std_p^2) || N(mu_q, diag std_q^2)), written out from the
    textbook formula: sum_j log(s_q/s_p) + (s_p^2 + (mu_p - mu_q)^2) / (2 s_q^2) - 1/2."""
    return (torch.log(std_q / std_p) + (std_p**2 + (mu_p - mu_q) ** 2) / (2 * std_q**2) - 0.5).sum(
        -1
    )


def batch(n, obs_dim=2, act_dim=1, seed=0, scale=0.1):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, obs_dim, generator=g)
    act = torch.rand(n, act_dim, generator=g) * 2 - 1
    next_obs = obs + scale * act.sum(-1, keepdim=True) + 0.05 * torch.randn(n, obs_dim, generator=g)
    return obs, act, next_obs


def model(seed, scale=0.1, obs_dim=2, act_dim=1, steps=30, **kwargs):
    settings = replace(BOOK_MODEL, lr=1e-3)
    m = GaussianDynamics(obs_dim, act_dim, SMALL, settings=settings, seed=seed, **kwargs)
    m.fit(*batch(400, obs_dim, act_dim, seed=seed, scale=scale), n_steps=steps)
    return m


@pytest.fixture(scope="module")
def teacher():
    return model(seed=0, scale=0.1)


@pytest.fixture(scope="module")
def student():
    return model(seed=1, scale=0.3)


# --------------------------------------------------------------------------- Teacher surprise


def test_teacher_surprise_is_the_negative_log_likelihood(teacher):
    """(N,) values equal -log N(s'; mean, diag std^2) of the Teacher's model,
    written out by hand (rel. 1e-5), and carry no gradient."""
    obs, act, next_obs = batch(64, seed=5)
    s = surprise.teacher_surprise(teacher, obs, act, next_obs)
    assert s.shape == (64,) and not s.requires_grad
    with torch.no_grad():
        dist = teacher(obs, act)
    var = dist.stddev**2
    expected = 0.5 * (
        ((next_obs - dist.mean) ** 2) / var + torch.log(var) + math.log(2 * math.pi)
    ).sum(-1)
    torch.testing.assert_close(s, expected, rtol=1e-5, atol=1e-5)


def test_teacher_surprise_is_larger_far_from_the_data(teacher):
    """Transitions far outside the training inputs (|obs| ~ 20 instead of ~1) with
    next states off the learned map are more surprising than held-out ones."""
    obs, act, next_obs = batch(200, seed=6)
    far = obs * 20
    s_near = surprise.teacher_surprise(teacher, obs, act, next_obs).mean()
    s_far = surprise.teacher_surprise(teacher, far, act, far + 5.0).mean()
    assert s_far > s_near + 10


# --------------------------------------------------------------------------- Student surprise


def test_student_surprise_is_zero_for_identical_models(teacher):
    """The same model, or a deep copy, gives KL 0 (abs. 1e-6) both exactly and
    with any number of samples."""
    obs, act, _ = batch(100, seed=7)
    twin = copy.deepcopy(teacher)
    for other in (teacher, twin):
        assert surprise.student_surprise(teacher, other, obs, act).abs().max() < 1e-6
        assert surprise.student_surprise(teacher, other, obs, act, n_samples=3).abs().max() < 1e-6


def test_student_surprise_equals_closed_form_kl(teacher, student):
    """Exact mode equals the diagonal-Gaussian KL formula applied to the two models'
    means and stds (rel. 1e-4), and is positive for differing models."""
    obs, act, _ = batch(256, seed=8)
    kl = surprise.student_surprise(teacher, student, obs, act)
    assert kl.shape == (256,) and not kl.requires_grad
    with torch.no_grad():
        p, q = teacher(obs, act), student(obs, act)
    expected = kl_by_formula(p.mean, p.stddev, q.mean, q.stddev)
    torch.testing.assert_close(kl, expected, rtol=1e-4, atol=1e-6)
    assert (kl > 0).all()
    # KL is not symmetric: swapping the roles changes the value
    assert not torch.allclose(kl, surprise.student_surprise(student, teacher, obs, act))


def test_monte_carlo_estimate_converges_to_the_exact_kl(teacher, student):
    """The k-sample estimate's error shrinks like 1/sqrt(k): averaged over the batch
    its absolute error falls from k = 1 to 100 to 10,000, and at k = 10,000 it is
    below 5% of the mean KL. Over many repetitions the one-sample estimate is
    unbiased: its mean is within 4 standard errors of the exact value."""
    obs, act, _ = batch(64, seed=9)
    exact = surprise.student_surprise(teacher, student, obs, act)
    torch.manual_seed(0)
    errors = []
    for k in (1, 100, 10_000):
        est = surprise.student_surprise(teacher, student, obs, act, n_samples=k)
        assert est.shape == exact.shape
        errors.append((est - exact).abs().mean().item())
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 0.05 * exact.mean().item()

    ones = torch.stack(
        [surprise.student_surprise(teacher, student, obs, act, n_samples=1) for _ in range(400)]
    )
    sem = ones.std(0) / math.sqrt(len(ones))
    assert ((ones.mean(0) - exact).abs() < 4 * sem + 1e-6).float().mean() > 0.95


def test_student_surprise_rejects_mismatched_models(teacher):
    """Models over different observation sizes, action sizes or action kinds raise;
    so does a non-positive or fractional number of samples."""
    obs, act, _ = batch(10)
    others = [
        GaussianDynamics(3, 1, SMALL),
        GaussianDynamics(2, 2, SMALL),
        GaussianDynamics(2, 1, SMALL, discrete_actions=True),
    ]
    for other in others:
        with pytest.raises(ValueError, match="share observation and action spaces"):
            surprise.student_surprise(teacher, other, obs, act)
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="n_samples"):
            surprise.student_surprise(teacher, teacher, obs, act, n_samples=bad)


# --------------------------------------------------------------------------- eta


@pytest.mark.parametrize(
    ("eta0", "rewards", "expected"),
    [
        (0.01, np.zeros(1000), 0.01),  # no reward yet: full weight
        (0.01, [0.0] * 999 + [100.0], 0.01),  # mean 0.1 < 1: still full weight
        (0.01, [0.0] * 90 + [100.0] * 10, 0.01 / 10),  # mean 10
        (0.05, [2.0, 4.0], 0.05 / 3),  # mean 3
        (0.05, [1.0, 1.0], 0.05),  # mean exactly 1
        (0.0, [5.0, 5.0], 0.0),  # eta0 0 switches the term off
        (0.02, [-4.0, -2.0], 0.02),  # negative mean: max(1, -3) = 1
        (0.002, torch.full((5,), 2.0), 0.001),  # tensors accepted
    ],
)
def test_surprise_weight_hand_computed(eta0, rewards, expected):
    """eta0 / max(1, mean r) on cases worked out by hand (rel. 1e-12)."""
    assert surprise.surprise_weight(eta0, rewards) == pytest.approx(expected, rel=1e-12)


def test_surprise_weight_absolute_mode():
    """With absolute=True the mean of |r| is used (the authors' code): [-3, 3] -> eta0/3."""
    assert surprise.surprise_weight(0.03, [-3.0, 3.0], absolute=True) == pytest.approx(0.01)
    assert surprise.surprise_weight(0.03, [-3.0, 3.0]) == pytest.approx(0.03)


@pytest.mark.parametrize(
    ("eta0", "rewards", "message"),
    [
        (-0.01, [0.0], "eta0 must be a finite number >= 0"),
        (math.nan, [0.0], "eta0 must be a finite number >= 0"),
        (math.inf, [0.0], "eta0"),
        ("0.1", [0.0], "eta0"),
        (0.01, [], "empty"),
        (0.01, [0.0, math.nan], "NaN or inf"),
    ],
)
def test_surprise_weight_bad_input(eta0, rewards, message):
    with pytest.raises(ValueError, match=message):
        surprise.surprise_weight(eta0, rewards)


# --------------------------------------------------------------------------- shaped reward


def test_shaped_reward_combines_the_terms(teacher, student):
    """r_e + eta_T * teacher surprise - eta_S * student surprise, term by term (rel. 1e-5)."""
    obs, act, next_obs = batch(128, seed=10)
    r_e = torch.zeros(128)
    r_e[::10] = 100.0
    eta_t, eta_s = 0.01, 0.05
    r = surprise.shaped_reward(
        teacher, student, obs, act, next_obs, r_e, eta_teacher=eta_t, eta_student=eta_s
    )
    expected = (
        r_e
        + eta_t * surprise.teacher_surprise(teacher, obs, act, next_obs)
        - eta_s * surprise.student_surprise(teacher, student, obs, act)
    )
    assert r.reward.shape == (128,)
    torch.testing.assert_close(r.reward, expected, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(r.intrinsic, expected - r_e, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(
        r.student_surprise, surprise.student_surprise(teacher, student, obs, act)
    )
    # the surprise-maximisation baseline: no Student, eta_S = 0
    r_base = surprise.shaped_reward(
        teacher, None, obs, act, next_obs, r_e.numpy(), eta_teacher=eta_t, eta_student=0.0
    )
    torch.testing.assert_close(
        r_base.reward, r_e + eta_t * surprise.teacher_surprise(teacher, obs, act, next_obs)
    )
    assert r_base.student_surprise is None


def test_shaped_reward_runs_each_model_once(teacher, student):
    """One forward pass of each model gives both surprises, bit for bit the same
    as the two separate functions, in both the exact and the sampled KL."""
    obs, act, next_obs = batch(64, seed=11)
    r_e = torch.zeros(64)
    calls = {"teacher": 0, "student": 0}
    hooks = [
        m.register_forward_hook(lambda *_, name=name: calls.__setitem__(name, calls[name] + 1))
        for name, m in (("teacher", teacher), ("student", student))
    ]
    try:
        for k in (None, 3):
            calls.update(teacher=0, student=0)
            torch.manual_seed(5)
            r = surprise.shaped_reward(
                teacher, student, obs, act, next_obs, r_e,
                eta_teacher=0.01, eta_student=0.05, n_samples=k,
            )  # fmt: skip
            assert calls == {"teacher": 1, "student": 1}
            torch.manual_seed(5)
            kl = surprise.student_surprise(teacher, student, obs, act, n_samples=k)
            assert torch.equal(r.student_surprise, kl)
            assert torch.equal(
                r.teacher_surprise, surprise.teacher_surprise(teacher, obs, act, next_obs)
            )
    finally:
        for h in hooks:
            h.remove()
    with pytest.raises(ValueError, match="n_samples must be None"):
        surprise.shaped_reward(
            teacher, student, obs, act, next_obs, r_e,
            eta_teacher=0.0, eta_student=0.0, n_samples=0,
        )  # fmt: skip


def test_shaped_reward_bad_input(teacher, student):
    """Negative weights, a missing Student with eta_S > 0, mismatched models and
    rewards of the wrong length raise ValueError."""
    obs, act, next_obs = batch(16)
    r_e = torch.zeros(16)
    kw = {"eta_teacher": 0.01, "eta_student": 0.01}
    with pytest.raises(ValueError, match="eta_teacher"):
        surprise.shaped_reward(
            teacher, student, obs, act, next_obs, r_e, eta_teacher=-1.0, eta_student=0.0
        )
    with pytest.raises(ValueError, match="eta_student"):
        surprise.shaped_reward(
            teacher, student, obs, act, next_obs, r_e, eta_teacher=0.0, eta_student=-0.1
        )
    with pytest.raises(ValueError, match="student is None"):
        surprise.shaped_reward(teacher, None, obs, act, next_obs, r_e, **kw)
    with pytest.raises(ValueError, match="share observation and action spaces"):
        surprise.shaped_reward(teacher, GaussianDynamics(2, 3), obs, act, next_obs, r_e, **kw)
    with pytest.raises(ValueError, match=r"extrinsic_rewards must have shape \(16,\)"):
        surprise.shaped_reward(teacher, student, obs, act, next_obs, r_e[:5], **kw)


def test_shaped_reward_of_stacked_members_is_each_members_own():
    """The engine's form, M stacked models with (M, N) inputs and M weights,
    gives each member the reward its own model gives it alone (rel. 1e-5: the
    stacked layers multiply through ``baddbmm``, a lone model through plain
    GEMM, which round differently at about 1e-7)."""
    from surprise_lib.learning.stacked_dynamics import StackedDynamics

    teachers = [GaussianDynamics(2, 1, SMALL, seed=s) for s in (3, 4, 5)]
    students = [GaussianDynamics(2, 1, SMALL, seed=s) for s in (6, 7, 8)]
    stacked_t, stacked_s = StackedDynamics(teachers), StackedDynamics(students)
    data = [batch(64, seed=20 + m) for m in range(3)]
    obs, act, next_obs = (torch.stack([d[i] for d in data]) for i in range(3))
    r_e = torch.zeros(3, 64)
    r_e[:, ::7] = 1.0
    eta_t, eta_s = [0.01, 0.0, 0.2], [0.05, 0.3, 0.0]
    r = surprise.shaped_reward(
        stacked_t, stacked_s, obs, act, next_obs, r_e, eta_teacher=eta_t, eta_student=eta_s
    )
    assert r.reward.shape == (3, 64)
    for m in range(3):
        alone = surprise.shaped_reward(
            teachers[m], students[m], *data[m], r_e[m],
            eta_teacher=eta_t[m], eta_student=eta_s[m],
        )  # fmt: skip
        torch.testing.assert_close(r.reward[m], alone.reward, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(r.student_surprise[m], alone.student_surprise)
    with pytest.raises(ValueError, match="one weight per stacked member"):
        surprise.shaped_reward(
            stacked_t, stacked_s, obs, act, next_obs, r_e, eta_teacher=0.1, eta_student=eta_s
        )
    with pytest.raises(ValueError, match=r"eta_student\[1\]"):
        surprise.shaped_reward(
            stacked_t, stacked_s, obs, act, next_obs, r_e,
            eta_teacher=eta_t, eta_student=[0.1, -0.2, 0.0],
        )  # fmt: skip
    with pytest.raises(ValueError, match=r"next_obs must have shape \(3, 64, 2\)"):
        surprise.shaped_reward(
            stacked_t, stacked_s, obs, act, next_obs[:, :10], r_e,
            eta_teacher=eta_t, eta_student=eta_s,
        )  # fmt: skip
