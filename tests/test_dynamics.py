"""Tests of `surprise_lib.learning.dynamics`: the Gaussian NLL against its closed form,
recovery of a known linear-Gaussian system, bounded variances, the replay,
bad-input errors, saving/loading and determinism."""

from __future__ import annotations

import copy
import io
import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from surprise_lib.learning.dynamics import (
    AUTHORS_MODEL,
    BOOK_MODEL,
    DynamicsSettings,
    GaussianDynamics,
    gaussian_nll,
    soft_clamp,
)
from surprise_lib.learning.stacked_dynamics import StackedReplay

torch.set_num_threads(1)

SMALL = (16, 16)


def make_model(obs_dim=2, act_dim=1, hidden=SMALL, *, discrete_actions=False, seed=None,
               base=BOOK_MODEL, **settings):  # fmt: skip
    """A model with ``base``'s settings (the book's standardised model unless
    a test says otherwise) and ``settings`` changed."""
    return GaussianDynamics(
        obs_dim,
        act_dim,
        hidden,
        discrete_actions=discrete_actions,
        settings=replace(base, **settings),
        seed=seed,
    )


def nll_by_formula(mean, std, x):
    """-log N(x; mean, diag(std^2)) written out, summed over the last axis."""
    var = std**2
    return 0.5 * (((x - mean) ** 2) / var + torch.log(var) + math.log(2 * math.pi)).sum(-1)


def random_batch(n, obs_dim=2, act_dim=1, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, obs_dim, generator=g)
    act = torch.rand(n, act_dim, generator=g) * 2 - 1
    next_obs = obs + 0.1 * torch.randn(n, obs_dim, generator=g)
    return obs, act, next_obs


def fitted_model(**kwargs):
    torch.manual_seed(0)
    model = make_model(2, 1, SMALL, **kwargs)
    model.fit(*random_batch(300))
    return model


# --------------------------------------------------------------------------- the loss


def test_gaussian_nll_equals_closed_form_and_paper_loss():
    """`gaussian_nll` equals 0.5 * sum[(x-mu)^2/var + log var + log 2pi] (rel. 1e-5),
    and twice its sum minus N*D*log(2pi) is the paper's loss (Mahalanobis + log det)."""
    g = torch.Generator().manual_seed(1)
    n, d = 50, 3
    mean = torch.randn(n, d, generator=g)
    log_var = torch.randn(n, d, generator=g)
    target = torch.randn(n, d, generator=g)
    nll = gaussian_nll(mean, log_var, target)
    assert nll.shape == (n,)
    expected = nll_by_formula(mean, torch.exp(0.5 * log_var), target)
    torch.testing.assert_close(nll, expected, rtol=1e-5, atol=1e-5)

    var = torch.exp(log_var)
    paper_loss = (((mean - target) ** 2) / var).sum() + torch.log(var.prod(-1)).sum()
    torch.testing.assert_close(2 * nll.sum() - n * d * math.log(2 * math.pi), paper_loss)


def test_model_distribution_shapes_and_log_prob():
    """model(obs, act) has batch shape (N,), event shape (obs_dim,), and its log_prob
    equals the closed-form Gaussian density of its mean and stddev (rel. 1e-5)."""
    model = fitted_model()
    obs, act, next_obs = random_batch(40, seed=5)
    dist = model(obs, act)
    assert isinstance(dist, torch.distributions.Distribution)
    assert dist.batch_shape == (40,) and dist.event_shape == (2,)
    assert dist.mean.shape == dist.stddev.shape == (40, 2)
    expected = nll_by_formula(dist.mean, dist.stddev, next_obs)
    torch.testing.assert_close(-dist.log_prob(next_obs), expected, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(model.nll(obs, act, next_obs), expected, rtol=1e-5, atol=1e-5)


def test_fit_reports_the_nll_of_its_batch():
    """With lr=0 the weights stay put; with fewer transitions than `minibatch_size` each
    step uses all of them, so every reported loss equals the mean closed-form NLL
    of the data in observation units (rel. 1e-4)."""
    torch.manual_seed(0)
    model = make_model(2, 1, SMALL, lr=0.0, steps_per_fit=3)
    obs, act, next_obs = random_batch(100)
    losses = model.fit(obs, act, next_obs)
    assert len(losses) == 3
    with torch.no_grad():
        dist = model(obs, act)
        expected = nll_by_formula(dist.mean, dist.stddev, next_obs).mean().item()
    assert losses == pytest.approx([expected] * 3, rel=1e-4)


def test_fit_lowers_the_loss():
    """Two hundred Adam steps at lr 1e-3 lower the NLL of a nearly noiseless linear
    map by at least 1 nat (measured: about 2.5)."""
    torch.manual_seed(0)
    model = make_model(2, 1, SMALL, lr=1e-3)
    obs, act, _ = random_batch(500)
    next_obs = obs + 0.3 * obs.flip(-1) + 0.5 * act + 0.01 * torch.randn(500, 2)
    losses = model.fit(obs, act, next_obs, n_steps=200)
    assert np.mean(losses[-20:]) < np.mean(losses[:20]) - 1.0


# --------------------------------------------------------------------------- recovery


A = torch.tensor([[0.9, 0.2], [-0.1, 0.8]])
B = torch.tensor([[0.5], [-0.3]])
C = torch.tensor([0.1, -0.2])
SIGMA = torch.tensor([0.1, 0.05])


def linear_gaussian(n, generator):
    obs = torch.rand(n, 2, generator=generator) * 2 - 1
    act = torch.rand(n, 1, generator=generator) * 2 - 1
    noise = SIGMA * torch.randn(n, 2, generator=generator)
    return obs, act, obs @ A.T + act @ B.T + C + noise


@pytest.mark.parametrize("predict_delta", [True, False])
def test_recovers_linear_gaussian_system(predict_delta):
    """On s' = A s + B a + c + N(0, diag(sigma^2)) with s, a uniform in [-1, 1]:
    - the RMS error of the predicted mean against A s + B a + c is below 0.3 sigma
      in each coordinate (measured about 0.1 sigma);
    - the median predicted std is within 15% of sigma, and every predicted std
      within 30% (measured within 3% and 15%);
    - the held-out NLL is within 0.1 nats of the true model's (measured about 0.02)."""
    g = torch.Generator().manual_seed(0)
    obs, act, next_obs = linear_gaussian(20_000, g)
    model = make_model(2, 1, None, lr=1e-3, seed=0, predict_delta=predict_delta)
    model.fit(obs, act, next_obs, n_steps=1500)

    test_obs, test_act, test_next = linear_gaussian(2000, g)
    with torch.no_grad():
        dist = model(test_obs, test_act)
        true_mean = test_obs @ A.T + test_act @ B.T + C
        rms = ((dist.mean - true_mean) ** 2).mean(0).sqrt()
        ratio = dist.stddev / SIGMA
        nll = model.nll(test_obs, test_act, test_next).mean()
    true_nll = nll_by_formula(true_mean, SIGMA.expand_as(true_mean), test_next).mean()
    assert (rms < 0.3 * SIGMA).all(), rms / SIGMA
    assert ((ratio.median(0).values - 1).abs() < 0.15).all(), ratio.median(0).values
    assert ((ratio - 1).abs() < 0.3).all(), (ratio.min(), ratio.max())
    assert abs(nll - true_nll) < 0.1, (nll, true_nll)


# --------------------------------------------------------------------------- variance bounds


def test_soft_clamp_stays_inside_and_is_near_identity_in_the_middle():
    """For inputs over +-1e4 the outputs lie in [low, high + softplus(low - high)]
    (the second hinge lifts the top by that tiny amount, 2.8e-5 here); the map is
    increasing; the middle of (-10, 10) moves by less than 1e-3."""
    x = torch.linspace(-1e4, 1e4, 100_001, dtype=torch.float64)
    y = soft_clamp(x, -10.0, 0.5)
    assert (y >= -10.0).all() and (y <= 0.5 + math.log1p(math.exp(-10.5)) + 1e-12).all()
    assert (torch.diff(y) >= 0).all()
    mid = torch.linspace(-3, 3, 61, dtype=torch.float64)
    assert (soft_clamp(mid, -10.0, 10.0) - mid).abs().max() < 1e-3


@pytest.mark.parametrize("raw", [-1e4, 1e4])
def test_predicted_variance_can_neither_collapse_nor_explode(raw):
    """Even when the log-variance head outputs +-1e4, the predicted std stays within
    target_std * exp(bounds / 2) (to 1e-4 relative, the soft top's overshoot):
    positive and finite."""
    model = fitted_model(log_var_bounds=(-8.0, 1.0))
    with torch.no_grad():
        model.log_var_head.weight.zero_()
        model.log_var_head.bias.fill_(raw)
    obs, act, _ = random_batch(20, seed=3)
    std = model(obs, act).stddev
    low = model.target_std * math.exp(-4.0)
    high = model.target_std * math.exp(0.5)
    assert torch.isfinite(std).all() and (std > 0).all()
    assert (std >= low * (1 - 1e-4)).all() and (std <= high * (1 + 1e-4)).all()


# --------------------------------------------------------------------------- discrete actions


def test_discrete_actions_are_one_hot_encoded():
    """With next_obs = obs + 1 for action 1 and obs - 1 for action 0, the fitted
    model's means for the two actions differ by 2 +- 0.3; (N,), (N, 1) and
    integral floats give identical predictions; only the observation columns
    of the input are standardised."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(2000, 5, generator=g)
    act = torch.randint(0, 2, (2000,), generator=g)
    next_obs = obs + (2.0 * act[:, None] - 1.0) + 0.05 * torch.randn(2000, 5, generator=g)
    model = make_model(5, 2, SMALL, discrete_actions=True, lr=3e-3)
    model.fit(obs, act, next_obs, n_steps=400)
    # observation columns are standardised, the one-hot columns left as they are
    torch.testing.assert_close(model.input_mean[:5], obs.mean(0))
    torch.testing.assert_close(model.input_std[:5], obs.std(0, correction=0))
    assert torch.equal(model.input_mean[5:], torch.zeros(2))
    assert torch.equal(model.input_std[5:], torch.ones(2))
    probe = torch.randn(50, 5, generator=g)
    with torch.no_grad():
        up = model(probe, torch.ones(50, dtype=torch.long)).mean
        down = model(probe, torch.zeros(50, dtype=torch.long)).mean
        gap = (up - down).mean().item()
        assert gap == pytest.approx(2.0, abs=0.3)
        ints = torch.randint(0, 2, (50,), generator=g)
        m1 = model(probe, ints).mean
        torch.testing.assert_close(model(probe, ints[:, None]).mean, m1, rtol=0, atol=0)
        torch.testing.assert_close(model(probe, ints.double().numpy()).mean, m1, rtol=0, atol=0)


# --------------------------------------------------------------------------- bad input


def _snapshot(model):
    buf = io.BytesIO()
    torch.save(model.state_dict(), buf)
    return buf.getvalue()


def _assert_same_state(a: bytes, model):
    before = torch.load(io.BytesIO(a), weights_only=True)
    after = model.state_dict()
    assert before.keys() == after.keys()
    for key in before:
        if key.endswith("_extra_state"):
            for part in ("inputs", "targets"):
                assert torch.equal(before[key]["replay"][part], after[key]["replay"][part])
            assert before[key]["replay"]["pos"] == after[key]["replay"]["pos"]
            assert (
                before[key]["optimizer"]["state"].keys() == after[key]["optimizer"]["state"].keys()
            )
            for i, st in before[key]["optimizer"]["state"].items():
                for name, value in st.items():
                    assert torch.equal(value, after[key]["optimizer"]["state"][i][name])
        else:
            assert torch.equal(before[key], after[key]), key


OBS, ACT, NXT = random_batch(30, seed=9)


def _with(t, index, value):
    t = t.clone()
    t[index] = value
    return t


BAD_CONTINUOUS = {
    "obs wrong width": ((torch.zeros(30, 3), ACT, NXT), r"obs must have shape \(N, 2\)"),
    "obs not 2-D": ((torch.zeros(30), ACT, NXT), r"obs must have shape"),
    "act wrong width": ((OBS, torch.zeros(30, 2), NXT), r"act must have shape \(N, 1\)"),
    "next_obs wrong width": ((OBS, ACT, torch.zeros(30, 1)), r"next_obs must have shape"),
    "act fewer rows": ((OBS, ACT[:10], NXT), r"act has 10 rows but obs has 30"),
    "next_obs more rows": ((OBS, ACT, torch.zeros(31, 2)), r"next_obs has 31 rows"),
    "NaN in obs": ((_with(OBS, (3, 1), math.nan), ACT, NXT), r"obs contains NaN or inf"),
    "inf in act": ((OBS, _with(ACT, (0, 0), math.inf), NXT), r"act contains NaN or inf"),
    "NaN in next_obs": ((OBS, ACT, _with(NXT, (7, 0), math.nan)), r"next_obs contains NaN"),
    "-inf in next_obs": ((OBS, ACT, _with(NXT, (7, 0), -math.inf)), r"next_obs contains"),
    "empty batch": ((OBS[:0], ACT[:0], NXT[:0]), r"empty batch"),
    "not numbers": ((OBS, ["a"] * 30, NXT), r"act must be a numeric array"),
}


@pytest.mark.parametrize("case", sorted(BAD_CONTINUOUS))
def test_bad_input_raises_and_leaves_model_untouched(case):
    """Each malformed batch raises ValueError naming the problem; the weights,
    statistics, replay and optimiser moments are bit-for-bit unchanged."""
    model = fitted_model()
    before = _snapshot(model)
    args, message = BAD_CONTINUOUS[case]
    with pytest.raises(ValueError, match=message):
        model.fit(*args)
    _assert_same_state(before, model)
    if case not in ("next_obs wrong width", "next_obs more rows") and "next_obs" not in case:
        with pytest.raises(ValueError, match=message):
            model(args[0], args[1])


@pytest.mark.parametrize(
    ("act", "message"),
    [
        (torch.tensor([0, 1, 2]), r"indices must lie in \[0, 1\]"),
        (torch.tensor([0, -1, 1]), r"indices must lie in \[0, 1\]"),
        (torch.tensor([0.0, 0.5, 1.0]), r"integer indices, got fractions"),
        (torch.tensor([[0, 1], [1, 0], [0, 0]]), r"shape \(N,\) or \(N, 1\)"),
        (torch.tensor([0.0, math.nan, 1.0]), r"act contains NaN"),
        (torch.tensor([0, 1]), r"act has 2 rows but obs has 3"),
    ],
)
def test_bad_discrete_actions(act, message):
    """Out-of-range, fractional, mis-shaped, NaN or mis-counted discrete actions raise."""
    torch.manual_seed(0)
    model = make_model(2, 2, SMALL, discrete_actions=True)
    model.fit(torch.zeros(4, 2), torch.tensor([0, 1, 0, 1]), torch.ones(4, 2))
    before = _snapshot(model)
    with pytest.raises(ValueError, match=message):
        model.fit(torch.zeros(3, 2), act, torch.zeros(3, 2))
    _assert_same_state(before, model)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"obs_dim": 0},
        {"hidden_sizes": ()},
        {"hidden_sizes": (16, 0)},
        {"log_var_bounds": (1.0, -1.0)},
        {"log_var_bounds": (-math.inf, 1.0)},
        {"lr": -1e-3},
        {"lr": math.nan},
        {"minibatch_size": 0},
        {"replay_capacity": 0},
        {"steps_per_fit": -1},
    ],
)
def test_bad_constructor_arguments(kwargs):
    """Nonsensical hyperparameters raise a ValueError naming them at construction
    (sizes by the model, the rest by its settings)."""
    name = next(iter(kwargs))
    with pytest.raises(ValueError, match=name):
        if name in ("obs_dim", "hidden_sizes"):
            GaussianDynamics(**{"obs_dim": 2, "act_dim": 1, **kwargs})
        else:
            DynamicsSettings(**kwargs)


# --------------------------------------------------------------------------- replay


def test_replay_keeps_the_most_recent_transitions():
    """A capacity-100 replay fed 60 + 60 + 60 transitions holds exactly the last 100;
    a single batch larger than the capacity keeps its last 100 rows."""
    torch.manual_seed(0)
    model = make_model(2, 1, SMALL, replay_capacity=100, steps_per_fit=1)
    obs = torch.arange(360, dtype=torch.float32).reshape(180, 2)
    act = torch.zeros(180, 1)
    for i in range(3):
        sl = slice(60 * i, 60 * (i + 1))
        model.fit(obs[sl], act[sl], obs[sl] + 1)
        assert model.replay_size == min(60 * (i + 1), 100)
    kept = model.get_extra_state()["replay"]["inputs"][:, 0]
    assert sorted(kept.tolist()) == obs[80:, 0].tolist()
    # the standardisation statistics describe what is kept
    torch.testing.assert_close(model.input_mean[:2], obs[80:].mean(0))

    model2 = make_model(2, 1, SMALL, replay_capacity=100, steps_per_fit=1)
    model2.fit(obs, act, obs + 1)
    assert model2.replay_size == 100
    kept2 = model2.get_extra_state()["replay"]["inputs"][:, 0]
    assert sorted(kept2.tolist()) == obs[80:, 0].tolist()


def test_stacked_replay_rows_are_the_members_rows_of_what_it_holds():
    """Minibatch rows read from the whole buffers (no copy of the filled part)
    are those of indexing the filled part, member by member, before and after
    the replay wraps round."""
    g = torch.Generator().manual_seed(0)
    replay = StackedReplay(3, 50, 4, 2)
    for n in (20, 20, 25):
        replay.add(torch.randn(3, n, 4, generator=g), torch.randn(3, n, 2, generator=g))
        idx = torch.randint(replay.size, (3, 30), generator=g)
        members = torch.arange(3).unsqueeze(1)
        inputs, targets = replay.rows(idx)
        torch.testing.assert_close(inputs, replay.inputs[members, idx], rtol=0, atol=0)
        torch.testing.assert_close(targets, replay.targets[members, idx], rtol=0, atol=0)


# --------------------------------------------------------------------------- saving, determinism


def test_state_dict_round_trip_gives_identical_outputs_and_training():
    """Saving with torch.save and loading with weights_only=True into a fresh model
    gives bit-identical predictions, and further fits of the two agree bit for bit
    (replay, Adam moments and minibatch generator are restored too)."""
    model = fitted_model(minibatch_size=64)
    model.fit(*random_batch(200, seed=1))
    buf = io.BytesIO()
    torch.save(model.state_dict(), buf)
    buf.seek(0)
    torch.manual_seed(123)  # a different initialisation, overwritten by the load
    clone = make_model(2, 1, SMALL, minibatch_size=64)
    clone.load_state_dict(torch.load(buf, weights_only=True))

    obs, act, next_obs = random_batch(50, seed=2)
    with torch.no_grad():
        a, b = model(obs, act), clone(obs, act)
    assert torch.equal(a.mean, b.mean) and torch.equal(a.stddev, b.stddev)
    assert clone.replay_size == model.replay_size

    more = random_batch(100, seed=3)
    assert model.fit(*more) == clone.fit(*more)
    for p, q in zip(model.parameters(), clone.parameters(), strict=True):
        assert torch.equal(p, q)


def _train(seed=None):
    model = make_model(2, 1, SMALL, minibatch_size=32, seed=seed)
    losses = []
    for i in range(3):
        losses += model.fit(*random_batch(100, seed=i))
    return model, losses


def test_same_torch_seed_gives_the_same_model():
    """torch.manual_seed before construction fixes initialisation and minibatches;
    a different seed gives different results; the `seed` argument works regardless
    of the global generator."""
    torch.manual_seed(7)
    m1, l1 = _train()
    torch.manual_seed(7)
    m2, l2 = _train()
    torch.manual_seed(8)
    m3, l3 = _train()
    assert l1 == l2 and l1 != l3
    for p, q in zip(m1.parameters(), m2.parameters(), strict=True):
        assert torch.equal(p, q)

    torch.manual_seed(0)
    s1, k1 = _train(seed=3)
    torch.manual_seed(1)
    s2, k2 = _train(seed=3)
    assert k1 == k2


def test_deepcopy_is_independent():
    """A deep copy keeps its own replay and optimiser: fitting the copy leaves the original."""
    model = fitted_model()
    twin = copy.deepcopy(model)
    before = _snapshot(model)
    twin.fit(*random_batch(50, seed=4))
    _assert_same_state(before, model)
    assert twin.replay_size == model.replay_size + 50


# --------------------------------------------------------------------------- the authors' model


def _heads_by_hand(model, obs, act):
    """The authors' regressor written out: raw inputs through the ReLU layers,
    the mean of s' itself, the log-variance bent into [-2, 2] by two softplus
    hinges."""
    x = torch.cat([obs, act], dim=-1)
    for layer in model.body:
        x = layer(x)
    mean = model.mean_head(x)
    raw = model.log_var_head(x)
    softplus = torch.nn.functional.softplus
    upper = 2.0 - softplus(2.0 - raw)
    return mean, -2.0 + softplus(upper + 2.0)


def test_authors_model_nll_and_kl_by_hand():
    """On a tiny batch the authors' model (the default settings) predicts s'
    with no standardisation: its NLL and the KL between two such models equal
    the formulas written out by hand, and fitting never rescales anything."""
    assert DynamicsSettings() == AUTHORS_MODEL
    assert (AUTHORS_MODEL.predict_delta, AUTHORS_MODEL.standardise) == (False, False)
    assert AUTHORS_MODEL.log_var_bounds == (-2.0, 2.0)
    teacher = GaussianDynamics(2, 1, (8,), seed=0)
    student = GaussianDynamics(2, 1, (8,), seed=1)
    obs, act, next_obs = random_batch(5, seed=7)
    obs, next_obs = 3.0 * obs + 10.0, 3.0 * next_obs + 10.0  # far from unit scale
    teacher.fit(obs, act, next_obs)
    assert torch.equal(teacher.input_mean, torch.zeros(3))
    assert torch.equal(teacher.target_std, torch.ones(2))
    with torch.no_grad():
        m_t, lv_t = _heads_by_hand(teacher, obs, act)
        m_s, lv_s = _heads_by_hand(student, obs, act)
        var_t, var_s = lv_t.exp(), lv_s.exp()
        nll = 0.5 * ((next_obs - m_t) ** 2 / var_t + lv_t + math.log(2 * math.pi)).sum(-1)
        kl = 0.5 * (var_t / var_s + (m_s - m_t) ** 2 / var_s - 1 + lv_s - lv_t).sum(-1)
        torch.testing.assert_close(teacher.nll(obs, act, next_obs), nll, rtol=1e-5, atol=1e-5)
        from surprise_lib.learning.surprise import student_surprise

        torch.testing.assert_close(
            student_surprise(teacher, student, obs, act), kl, rtol=1e-5, atol=1e-5
        )
        # No standard deviation below exp(-1), none above e.
        std = teacher(obs, act).stddev
    assert (std >= math.exp(-1.0) * (1 - 1e-6)).all() and (std <= math.e * (1 + 1e-6)).all()


def test_fresh_optimizer_restarts_adam_every_fit():
    """With fresh_optimizer the Adam moments after a fit depend only on that fit."""
    kept = make_model(base=AUTHORS_MODEL, seed=0)
    fresh = make_model(base=AUTHORS_MODEL, seed=0, fresh_optimizer=True)
    for model in (kept, fresh):
        model.fit(*random_batch(100, seed=0))
        model.fit(*random_batch(100, seed=1))
    steps = [s["step"].item() for s in fresh.optimizer.state.values()]
    assert set(steps) == {10.0}
    assert {s["step"].item() for s in kept.optimizer.state.values()} == {20.0}
