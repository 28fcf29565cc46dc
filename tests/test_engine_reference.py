"""Every stacked update of the engine, member by member, against ``engine_reference``.

Each test builds three members that differ (their own seeds, weights,
log-stds and data), runs one update of the engine,
:mod:`surprise_lib.learning.stacked_dynamics`, :mod:`surprise_lib.engine.sampler` or
:meth:`surprise_lib.engine.loop.BatchLoop._shaped_reward` on all of them at
once, and then checks each member alone against the per-member reference of
``tests/engine_reference.py`` given the same inputs and the same generator
states.

Tolerances compare the *change* an update makes (new minus old parameters)
with the reference's change, relative to the largest entry of the latter:
the change is what an update computes, and comparing it is far stricter
than comparing parameters that barely move.
"""

from __future__ import annotations

import copy
from dataclasses import replace

import engine_reference as ref
import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

from surprise_lib.engine.config import TeachingConfig
from surprise_lib.engine.loop import BatchLoop
from surprise_lib.engine.sampler import StackedSampler
from surprise_lib.envs import CARTPOLE, HALFCHEETAH, MOUNTAINCAR
from surprise_lib.learning import trpo
from surprise_lib.learning.bc import clone_students
from surprise_lib.learning.dynamics import (
    AUTHORS_CODE_FIT,
    AUTHORS_MODEL,
    BOOK_MODEL,
    GaussianDynamics,
)
from surprise_lib.learning.policies import CategoricalPolicy, GaussianPolicy, ValueFunction
from surprise_lib.learning.ppo import ppo_steps
from surprise_lib.learning.stacked import MemberAdam, StackedPolicy, StackedValue
from surprise_lib.learning.stacked_dynamics import StackedDynamics
from surprise_lib.learning.surprise import shaped_reward
from surprise_lib.learning.trpo import trpo_steps
from surprise_lib.learning.values import centre, fit_values

M = 3  # members per test; the engine never sees a batch of one (see surprise_lib.learning.stacked)
N = 256  # rows per member: a quarter of the classic-control tasks' batch of 1000
#: The library's settings of a run; the tests take their learners' settings from it.
SETTINGS = TeachingConfig(experiment="mountaincar")
TRPO = SETTINGS.teacher.trpo  # max KL 0.01, 10 CG iterations, damping 1e-5, 15 x 0.8
TEACHER = SETTINGS.teacher.policy_hidden  # (128, 128)


@pytest.fixture(autouse=True)
def one_thread():
    """One torch thread, as the engine trains (and the machine is shared)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


# --------------------------------------------------------------------- inputs
#: (observation size, action size or count) of the policies tested: HalfCheetah's
#: Gaussian Teacher, and categoricals of three and of two actions (CartPole's).
SHAPES = {"gaussian": (17, 6), "categorical3": (5, 3), "categorical2": (5, 2)}


def members(kind: str, hidden=TEACHER, seed: int = 0, dtype=torch.float32) -> StackedPolicy:
    """Three policies of a kind of :data:`SHAPES`, stacked (see :func:`policies`)."""
    obs_dim, act = SHAPES[kind]
    return policies(obs_dim, act, kind != "gaussian", hidden, seed, dtype)


def policies(obs_dim, act, discrete, hidden=TEACHER, seed=0, dtype=torch.float32):
    """Three single-run policies, each initialised from its own seed (the
    Gaussians with log-stds -0.5, -0.1 and 0.3), stacked."""
    out = []
    for m in range(M):
        torch.manual_seed(1000 * seed + m)
        if discrete:
            policy = CategoricalPolicy(obs_dim, act, hidden)
        else:
            policy = GaussianPolicy(obs_dim, act, hidden)
            with torch.no_grad():
                policy.log_std.fill_(-0.5 + 0.4 * m)
        out.append(policy.to(dtype))
    return StackedPolicy(out)


def data(policy: StackedPolicy, seed: int = 0):
    """Standard-normal observations (M, N, obs_dim), actions drawn from each
    member's policy and centred random advantages (M, N), different for every member."""
    dtype = policy.net.weights[0].dtype
    obs_dim = policy.net.weights[0].shape[2]
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        obs = torch.randn(M, N, obs_dim).to(dtype)
        with torch.no_grad():
            act = policy(obs).sample()
        adv = centre(torch.randn(M, N)).to(dtype)
    return obs, act, adv


def generators(seed: int) -> list[torch.Generator]:
    return [torch.Generator().manual_seed(seed + m) for m in range(M)]


def assert_step_close(engine: ref.Params, reference: ref.Params, start: ref.Params, rtol, what):
    """The engine's change ``engine - start`` equals the reference's
    ``reference - start`` to ``rtol`` times the reference change's largest
    entry, plus two units in the last place of each parameter (both sides
    store their results rounded to the parameters' precision)."""
    change = {k: reference[k].double() - start[k].double() for k in start}
    scale = max(c.abs().max().item() for c in change.values())
    assert scale > 0, f"{what}: the reference did not move"
    excess = {}
    for k, c in change.items():
        error = (engine[k].double() - start[k].double() - c).abs()
        ulps = 2 * torch.finfo(start[k].dtype).eps * start[k].double().abs()
        excess[k] = (error - ulps).max().item()
    worst = max(excess, key=excess.get)
    assert excess[worst] <= rtol * scale, (
        f"{what}: {worst} differs from the reference by {excess[worst]:.3g} beyond rounding, "
        f"{excess[worst] / scale:.3g} of the largest change {scale:.3g} (allowed {rtol:g})"
    )


# --------------------------------------------------------------------- TRPO
def check_trpo(policy: StackedPolicy, obs, act, adv, settings, rtol: float) -> list[int]:
    """Run ``trpo_steps`` on all members and hold each member to ``ref.trpo_step``:
    whether it was accepted, its step (to ``rtol``), its number of backtracks and
    its KL (to ``rtol`` relative). Returns the members' backtracks."""
    start = [ref.member_params(policy, m) for m in range(M)]
    stats = trpo_steps(policy, obs, act, adv, settings)
    for m in range(M):
        new, kl, backtracks, accepted = ref.trpo_step(start[m], obs[m], act[m], adv[m], settings)
        what, engine = f"member {m}", ref.member_params(policy, m)
        assert bool(stats.accepted[m]) == accepted, f"{what}: accepted"
        if accepted:
            assert_step_close(engine, new, start[m], rtol, what)
        else:
            assert all(torch.equal(engine[k], start[m][k]) for k in engine), f"{what} moved"
        assert int(stats.backtracks[m]) == backtracks, f"{what}: backtracks"
        assert stats.kl[m].item() == pytest.approx(kl, rel=rtol, abs=1e-12), f"{what}: KL"
    return stats.backtracks.tolist()


# Tolerances on the step, relative to its largest entry (measured worst case in brackets):
# - float64, Gaussian and 3-action categorical: 1e-10 (2e-13). Both sides compute the
#   gradient and the Fisher products to 1e-16 (in other orders of summation); ten CG
#   iterations amplify that about tenfold on these inputs.
# - float64, 2-action categorical: 1e-4 (5e-8; up to 2e-6 for other seeds). The same
#   mathematics, but on a two-action softmax policy ten CG iterations amplify a 1e-15
#   relative change of the gradient 1e6- to 1e9-fold (measured on the reference alone),
#   so two exact implementations part at 1e-6. In float32 the two-action step is
#   rounding: the float32 reference differs from the float64 one by 20-60 %, as does
#   the engine, which is why this case is compared in float64 only.
# - float32, Gaussian and 3-action categorical: 1e-4 (1.1e-5; the float32 reference
#   itself differs from the float64 one by 4e-6): float32 rounding (6e-8) of the
#   gradient, of the sigmoid-based tanh (2e-7) and of the products, amplified by CG.
#   One CG iteration fewer changes the step by 7.6e-2 (the test after these).
TRPO_FLOAT32 = 1e-4
TRPO_CASES = [
    ("gaussian", torch.float64, 1e-10),
    ("categorical3", torch.float64, 1e-10),
    ("categorical2", torch.float64, 1e-4),
    ("gaussian", torch.float32, TRPO_FLOAT32),
    ("categorical3", torch.float32, TRPO_FLOAT32),
]


@pytest.mark.parametrize(("kind", "dtype", "rtol"), TRPO_CASES)
def test_a_trpo_step_is_each_members_reference_step(kind, dtype, rtol):
    policy = members(kind, dtype=dtype)
    check_trpo(policy, *data(policy), TRPO, rtol)


def test_a_wide_trust_region_backtracks_member_by_member():
    # max_kl 0.3: the quadratic model overshoots, and the members need 3, 4 and 4
    # backtracks (at the default 0.01: 1, 1 and 2). Checked, so that the line search
    # is exercised beyond its first tries.
    policy = members("gaussian", dtype=torch.float64)
    counts = check_trpo(policy, *data(policy), replace(TRPO, max_kl=0.3), 1e-10)
    assert min(counts) >= 2 and len(set(counts)) > 1, counts


def test_a_step_outside_the_trust_region_is_rejected():
    # Actions at the policies' means and positive advantages: the surrogate grows
    # as the log-stds shrink, so the natural gradient is all log-std (the mean
    # network's share of the step is below 3e-8). With max_kl = 50 the quadratic
    # model asks for log-std changes of -2.89, whose true mean KL (six dimensions of
    # (e^{-2u} - 1) / 2 + u) is 945 at the full step and 523 at 0.9 of it: both
    # tries break the bound 10- to 19-fold, far from any rounding.
    policy = members("gaussian")
    obs, _, _ = data(policy)
    with torch.no_grad():
        act = policy(obs).mean
    adv = torch.ones(M, N)
    settings = replace(TRPO, max_kl=50.0, max_backtracks=2, backtrack_ratio=0.9)
    start = [ref.member_params(policy, m) for m in range(M)]
    stats = trpo_steps(policy, obs, act, adv, settings)
    assert not stats.accepted.any()
    assert stats.backtracks.tolist() == [2] * M and stats.kl.tolist() == [0.0] * M
    for m in range(M):
        assert ref.member_params(policy, m).keys() == start[m].keys()
        for name, value in ref.member_params(policy, m).items():
            assert torch.equal(value, start[m][name]), f"member {m}'s {name} moved"
        assert ref.trpo_step(start[m], obs[m], act[m], adv[m], settings)[1:] == (0.0, 2, False)


def test_a_member_without_signal_takes_no_step_beside_members_that_do():
    # Member 1's advantages are all zero: its gradient is zero, CG returns zero,
    # the direction has no curvature and no step is tried (0 backtracks, not
    # accepted). Members 0 and 2 in the same batch take their own steps.
    policy = members("gaussian", dtype=torch.float64)
    obs, act, adv = data(policy)
    adv[1] = 0.0
    start = ref.member_params(policy, 1)
    assert ref.trpo_step(start, obs[1], act[1], adv[1], TRPO)[1:] == (0.0, 0, False)
    check_trpo(policy, obs, act, adv, TRPO, 1e-10)


def test_the_trpo_comparison_fails_when_the_engines_cg_is_wrong(monkeypatch):
    # The float32 comparison of TRPO_CASES against an engine whose conjugate
    # gradient stops one iteration short (9 instead of TRPO's 10): its
    # step is 7.6e-2 of the largest change away, 760 times the tolerance.
    right = trpo.conjugate_gradients

    def one_short(matrix_vector, b, cg_iterations, tolerance=1e-10):
        return right(matrix_vector, b, cg_iterations - 1, tolerance)

    policy = members("gaussian")
    inputs = data(policy)
    monkeypatch.setattr(trpo, "conjugate_gradients", one_short)
    with pytest.raises(AssertionError, match="member 0: .* differs from the reference"):
        check_trpo(policy, *inputs, TRPO, TRPO_FLOAT32)


def test_the_trpo_comparison_ignores_the_length_of_the_cg_solution(monkeypatch):
    # Scaling CG's answer changes nothing: the step is x * sqrt(2 max_kl / x^T F x),
    # the same for 1.5 x. So a wrong scale is no error, and the comparison agrees.
    right = trpo.conjugate_gradients

    def longer(matrix_vector, b, cg_iterations, tolerance=1e-10):
        return 1.5 * right(matrix_vector, b, cg_iterations, tolerance)

    policy = members("gaussian", dtype=torch.float64)
    inputs = data(policy)
    monkeypatch.setattr(trpo, "conjugate_gradients", longer)
    check_trpo(policy, *inputs, TRPO, 1e-10)


@pytest.mark.parametrize("kind", ["gaussian", "categorical2"])
@pytest.mark.parametrize("max_kl", [0.001, 0.01, 0.05])
def test_an_accepted_step_keeps_every_members_kl_within_the_bound(kind, max_kl):
    # In float32, where the two-action step itself depends on rounding (see
    # TRPO_CASES), the bound still holds: the line search measures it. The KL is
    # recomputed here in float64 in closed form from the engine's new weights;
    # it may exceed the engine's float32 measurement by rounding only (rel. 1e-5:
    # a mean of 256 float32 terms of a few 1e-3, each good to about 1e-7).
    policy = members(kind, seed=1)
    obs, act, adv = data(policy, seed=1)
    start = [ref.member_params(policy, m) for m in range(M)]
    stats = trpo_steps(policy, obs, act, adv, replace(TRPO, max_kl=max_kl))
    assert stats.accepted.all()
    for m in range(M):
        before, after = (
            {k: v.double() for k, v in p.items()} for p in (start[m], ref.member_params(policy, m))
        )
        old = ref.policy_distribution(before, obs[m].double())
        kl = ref.policy_kl(old, ref.policy_distribution(after, obs[m].double())).mean().item()
        assert kl <= max_kl * (1 + 1e-5), f"member {m}: KL {kl} above {max_kl}"
        assert stats.kl[m].item() == pytest.approx(kl, rel=1e-5), f"member {m}'s reported KL"


# --------------------------------------------------------------------- Adam updates
def test_member_adam_is_adam_for_every_member():
    # Five steps on a tensor that MemberAdam steps member by member (35 numbers per
    # member) and one it steps whole (16): the same elementwise formula in another
    # order, rel. 1e-6 of the change beyond two ulps (measured 1.6e-7).
    torch.manual_seed(0)
    shapes = {"a": (7, 5), "b": (4, 4)}
    stacked = {k: torch.nn.Parameter(torch.randn(M, *shape)) for k, shape in shapes.items()}
    start = [{k: p.detach()[m].clone() for k, p in stacked.items()} for m in range(M)]
    optimizer = MemberAdam(list(stacked.values()), lr=1e-2)
    adams, params = [ref.Adam(1e-2) for _ in range(M)], list(start)
    for _ in range(5):
        grads = {k: torch.randn(M, *shape) for k, shape in shapes.items()}
        for k, p in stacked.items():
            p.grad = grads[k].clone()
        optimizer.step()
        params = [adams[m].step(params[m], {k: g[m] for k, g in grads.items()}) for m in range(M)]
    for m in range(M):
        engine = {k: p.detach()[m] for k, p in stacked.items()}
        assert_step_close(engine, params[m], start[m], 1e-6, f"member {m}")


# Adam updates: tolerances on the change relative to its largest entry (measured worst
# case in brackets):
# - float64: 1e-10 (1e-12): the same mathematics, rounded otherwise at 1e-16.
# - float32: 3e-3 (PPO 2.7e-4 with two actions, 1.3e-5 Gaussian; behaviour cloning
#   8e-5; value fit 7e-5). Tens of float32 Adam steps are sensitive to the last bits
#   of the gradients (baddbmm against matmul, the sigmoid-based tanh): Adam divides by
#   sqrt(v), so an entry whose gradient is small or changes sign keeps its relative
#   error. The float32 reference differs from its own float64 run as much (up to 8e-4
#   in PPO, in at most 40 of 16384 entries); a real error in an update (a learning
#   rate, a clip, another minibatch) changes the step by tens of percent.
# The engine accumulates its returned losses in float32 even for float64 parameters,
# hence rel. 1e-5 on those.
ADAM_CASES = [(torch.float64, 1e-10), (torch.float32, 3e-3)]


def run_ppo(kind: str, dtype=torch.float32):
    """PPO on three members by the engine and by the reference (same generator states)."""
    policy = members(kind, seed=2, dtype=dtype)
    obs, act, adv = data(policy, seed=2)
    gens, s = generators(20), SETTINGS.teacher.ppo
    twins = [ref.copy_generator(g) for g in gens]
    start = [ref.member_params(policy, m) for m in range(M)]
    optimizer = MemberAdam(policy.parameters(), lr=s.lr)
    objective = ppo_steps(policy, optimizer, obs, act, adv, s, gens)
    refs = [ref.ppo_update(start[m], obs[m], act[m], adv[m], s, twins[m]) for m in range(M)]
    return policy, start, objective, refs


@pytest.mark.parametrize(("dtype", "rtol"), ADAM_CASES)
@pytest.mark.parametrize("kind", ["gaussian", "categorical2"])
def test_ppo_is_each_members_reference_update(kind, dtype, rtol):
    # The library's PPO: 10 passes of minibatches of 64 (40 Adam steps), clip 0.2, lr 2.5e-4.
    policy, start, objective, refs = run_ppo(kind, dtype)
    for m, (params, last_pass) in enumerate(refs):
        assert_step_close(ref.member_params(policy, m), params, start[m], rtol, f"member {m}")
        assert objective[m].item() == pytest.approx(last_pass, rel=1e-5, abs=1e-7)


@pytest.mark.parametrize(("dtype", "rtol"), ADAM_CASES)
def test_behaviour_cloning_is_each_members_reference_update(dtype, rtol):
    # The library's cloning: 16 minibatches of ceil(256 / 16) = 16 rows (16 Adam steps),
    # lr 1e-3; the Student's (64, 64) policy, cloning another policy's actions.
    s = SETTINGS.student
    student = members("gaussian", hidden=s.policy_hidden, seed=3, dtype=dtype)
    obs, act, _ = data(members("gaussian", seed=4, dtype=dtype), seed=3)
    gens = generators(30)
    twins = [ref.copy_generator(g) for g in gens]
    start = [ref.member_params(student, m) for m in range(M)]
    optimizer = MemberAdam(student.parameters(), lr=s.lr)
    losses = clone_students(student, optimizer, obs, act, s, gens)
    assert losses.shape == (M, s.minibatches_per_epoch * s.passes)
    for m in range(M):
        params, expected = ref.behaviour_clone(start[m], obs[m], act[m], s, twins[m])
        assert_step_close(ref.member_params(student, m), params, start[m], rtol, f"member {m}")
        np.testing.assert_allclose(losses[m].numpy(), expected, rtol=1e-5)


@pytest.mark.parametrize(("dtype", "rtol"), ADAM_CASES)
def test_the_value_fit_is_each_members_reference_fit(dtype, rtol):
    # The library's value fit: (128, 128), 10 passes of minibatches of 64 (40 steps), lr 2.5e-4;
    # returns of different scales per member.
    s, obs_dim = SETTINGS.teacher.value, SHAPES["gaussian"][0]
    nets = []
    for m in range(M):
        torch.manual_seed(50 + m)
        nets.append(ValueFunction(obs_dim, s.hidden_sizes).to(dtype))
    value_fn = StackedValue(nets)
    obs = torch.randn(M, N, obs_dim).to(dtype)
    returns = (torch.randn(M, N) * torch.tensor([[1.0], [3.0], [10.0]]) + 2.0).to(dtype)
    gens = generators(40)
    twins = [ref.copy_generator(g) for g in gens]
    start = [ref.member_params(value_fn, m) for m in range(M)]
    optimizer = MemberAdam(value_fn.parameters(), lr=s.lr)
    loss = fit_values(value_fn, optimizer, obs, returns, s, gens)
    for m in range(M):
        params, expected = ref.fit_value(start[m], obs[m], returns[m], s, twins[m])
        assert_step_close(ref.member_params(value_fn, m), params, start[m], rtol, f"member {m}")
        assert loss[m].item() == pytest.approx(expected, rel=1e-5)


# --------------------------------------------------------------------- dynamics
def dynamics_members(settings, discrete: bool, seed: int = 0):
    """Three Gaussian models of a classic-control task (MountainCar's 2 + 1 or
    CartPole's 5 + 2 actions), 3 x 64 ReLU as the task's settings derive."""
    obs_dim, act_dim = (5, 2) if discrete else (2, 1)
    settings = replace(settings, hidden_sizes=(64, 64, 64))
    return [
        GaussianDynamics(obs_dim, act_dim, discrete_actions=discrete, settings=settings, seed=s)
        for s in range(10 * seed, 10 * seed + M)
    ]


def transitions(obs_dim: int, discrete: bool, n: int, seed: int):
    """(M, n) transitions of a made-up smooth system, each member's its own scale."""
    g = torch.Generator().manual_seed(seed)
    scale = torch.tensor([0.5, 1.0, 2.0]).reshape(M, 1, 1)
    obs = scale * torch.randn(M, n, obs_dim, generator=g)
    if discrete:
        act = torch.randint(2, (M, n), generator=g)
        push = (2.0 * act - 1).unsqueeze(-1)
    else:
        act = torch.rand(M, n, 1, generator=g) * 2 - 1
        push = act
    noise = 0.01 * torch.randn(obs.shape, generator=g)
    next_obs = obs + 0.1 * torch.sin(obs) + 0.05 * push + noise
    return obs, act, next_obs


# Tolerances: the standardisation statistics are one reduction, rel. 1e-5 (measured
# 4e-6); the fits' losses are forward passes, rel. 1e-5 (3e-7); the weights' change
# after 20 (AUTHORS_CODE_FIT: 60) float32 Adam steps, 5e-4 of its largest entry (3e-5),
# for the reasons of ADAM_CASES. float64 is not possible here: the model converts
# every transition to float32 (surprise_lib.learning.transitions).
@pytest.mark.parametrize(
    ("settings", "discrete"),
    [(AUTHORS_MODEL, False), (BOOK_MODEL, True), (AUTHORS_CODE_FIT, False)],
    ids=["authors", "book-discrete", "authors-code-fit"],
)
def test_a_dynamics_fit_is_each_members_reference_fit(settings, discrete):
    models = dynamics_members(settings, discrete)
    twins = [ref.copy_generator(model._generator) for model in models]
    stacked = StackedDynamics(models)
    start = [ref.member_params(stacked, m) for m in range(M)]
    mine = [
        ref.DynamicsMember(dict(start[m]), ref.member_buffers(stacked, m), stacked.settings,
                           twins[m], discrete)
        for m in range(M)
    ]  # fmt: skip
    # Two fits of 200: the first on the whole replay (200 <= 256 rows), the second
    # on rows drawn with replacement from 400 (AUTHORS_CODE_FIT draws 64 in both).
    for fit in range(2):
        obs, act, next_obs = transitions(stacked.obs_dim, discrete, 200, seed=fit)
        losses = stacked.fit(obs, act, next_obs)
        for m in range(M):
            expected = mine[m].fit(obs[m], act[m], next_obs[m])
            np.testing.assert_allclose(losses[m].numpy(), expected, rtol=1e-5, err_msg=f"{m}")
            for name, buffer in ref.member_buffers(stacked, m).items():
                torch.testing.assert_close(buffer, mine[m].buffers[name], rtol=1e-5, atol=1e-6)
    for m in range(M):
        engine = ref.member_params(stacked, m)
        assert_step_close(engine, mine[m].params, start[m], 5e-4, f"member {m}")


# --------------------------------------------------------------------- shaped reward
def single_run_model(stacked: StackedDynamics, m: int, like: GaussianDynamics):
    """A copy of the single-run model ``like`` holding member ``m``'s weights and statistics."""
    model = copy.deepcopy(like)
    stacked.body.write_member(m, model.body)
    stacked.mean_head.write_member(m, torch.nn.Sequential(model.mean_head))
    stacked.log_var_head.write_member(m, torch.nn.Sequential(model.log_var_head))
    for name, buffer in stacked.named_buffers():
        getattr(model, name).copy_(buffer[m])
    return model


def stack(batches, name: str) -> torch.Tensor:
    return torch.stack([b.flat(name) for b in batches])


@pytest.mark.parametrize("kl_samples", [None, 1])
def test_the_shaped_reward_is_each_members_equation(kl_samples):
    # Three members with their own seeds and weights (the ballast, a fourth, is
    # checked too); member 1's rewards raised to a mean of about 3, so that its
    # eta_T is eta0_T / 3. Tolerance rel. 1e-5 plus 2e-6 (measured 3e-7): one forward
    # pass of each model (baddbmm against matmul); the terms are log-densities of a
    # few nats (float32 ulp about 5e-7) weighted by eta <= 0.3, and the Monte-Carlo KL
    # is a difference of two of them, so the error is absolute rather than relative.
    weights = [(0, "ours", 0.01, 0.05), (1, "surprise", 0.2, 0.0), (2, "ours", 0.0, 0.3)]
    configs = [
        TeachingConfig(experiment="mountaincar-power", seed=seed, method=method, epochs=1,
                       batch_size=200, num_envs=2, eta0_teacher=eta_t, eta0_student=eta_s,
                       kl_samples=kl_samples)
        for seed, method, eta_t, eta_s in weights
    ]  # fmt: skip
    loop = BatchLoop(configs)
    batches = loop._collect(loop.teacher_sampler, loop.teacher)  # the ballast's: member 0's
    batches[1].reward += 3.0
    students = loop._collect(loop.student_sampler, loop.student)
    loop.student_model.fit(*(stack(students, n) for n in ("obs", "env_act", "next_obs")))
    loop.student_fitted = True  # as after the first epoch: the Student term is on
    noise_streams = [ref.copy_generator(member.kl_generator) for member in loop.members]
    rows = [{} for _ in loop.members]
    shaped = loop._shaped_reward(batches, rows)
    delta = loop.settings.dynamics.predict_delta
    for m, (member, batch) in enumerate(zip(loop.members, batches, strict=True)):
        obs, act, next_obs = (batch.flat(n) for n in ("obs", "env_act", "next_obs"))
        p_t, p_s = (
            ref.dynamics_distribution(
                ref.member_params(model, m), ref.member_buffers(model, m), obs, act, delta
            )
            for model in (loop.teacher_model, loop.student_model)
        )
        noise = None
        if kl_samples is not None:
            noise = torch.randn((kl_samples, *obs.shape), generator=noise_streams[m])
        eta_s, reward = loop.eta_student[m], batch.flat("reward")
        expected, surprise_t, surprise_s = ref.shaped_reward(
            p_t, p_s, next_obs, reward, member.cfg.eta0_teacher, eta_s, noise
        )
        torch.testing.assert_close(shaped[m], expected, rtol=1e-5, atol=2e-6)
        assert rows[m]["teacher_surprise"] == pytest.approx(surprise_t.mean().item(), rel=1e-5)
        assert rows[m]["student_surprise"] == pytest.approx(surprise_s.mean().item(), rel=1e-5)
        expected_eta = member.cfg.eta0_teacher / max(1.0, reward.double().mean().item())
        assert rows[m]["eta_teacher"] == pytest.approx(expected_eta, rel=1e-12)
        if kl_samples is None:  # and the single-run equation of surprise.py agrees
            teacher, student = (
                single_run_model(stacked, m, like)
                for stacked, like in ((loop.teacher_model, member.teacher_model),
                                      (loop.student_model, member.student_model))
            )  # fmt: skip
            single = shaped_reward(teacher, student, obs, act, next_obs, reward,
                                   eta_teacher=expected_eta, eta_student=eta_s)  # fmt: skip
            torch.testing.assert_close(shaped[m], single.reward, rtol=1e-5, atol=2e-6)
    assert rows[1]["eta_teacher"] < configs[1].eta0_teacher / 2


# --------------------------------------------------------------------- sampler
def reference_actions(params: ref.Params, obs: np.ndarray, rng: np.random.Generator, space):
    """One member's actions at ``obs`` (n, obs_dim), drawn with ``rng`` as a
    single run draws them: ``mu + sigma * z`` with z ~ N(0, 1) in float32, or the
    inverse CDF of the softmax at a uniform u."""
    dist = ref.policy_distribution(params, torch.from_numpy(obs))
    if isinstance(space, spaces.Discrete):
        cdf = dist.probs.cumsum(-1).numpy()
        u = rng.random((len(obs), 1))
        return np.minimum((u > cdf).sum(axis=1), space.n - 1)
    noise = rng.standard_normal((len(obs), space.shape[0]), dtype=np.float32)
    return dist.mean.numpy() + dist.stddev.numpy() * noise


class GymMember:
    """One member's copies as gymnasium's own ``SyncVectorEnv`` of the single task
    (seeded as the sampler seeds them), its own action generator and its own
    episode bookkeeping; :meth:`check` replays a batch on them step by step."""

    def __init__(self, env_id, n, kwargs, reset_seed: int, action_seed: int) -> None:
        vector_kwargs = {"autoreset_mode": AutoresetMode.SAME_STEP}
        self.env = gym.make_vec(
            env_id, num_envs=n, vectorization_mode="sync", vector_kwargs=vector_kwargs, **kwargs
        )
        self.obs, _ = self.env.reset(seed=[reset_seed + i for i in range(n)])
        self.rng = np.random.default_rng(action_seed)
        self.ret, self.length, self.hit = np.zeros(n), np.zeros(n, int), np.zeros(n, bool)

    def check(self, batch, params: ref.Params, space) -> int:
        """Assert that ``batch`` is what these copies give; the number of episodes ended."""
        episodes = ([], [], [])
        for t in range(len(batch.obs)):
            np.testing.assert_array_equal(batch.obs[t].numpy(), self.obs.astype(np.float32))
            act = reference_actions(params, batch.obs[t].numpy(), self.rng, space)
            np.testing.assert_allclose(batch.act[t].numpy(), act, rtol=1e-5, atol=1e-5)
            applied = batch.act[t].numpy()
            if isinstance(space, spaces.Box):
                applied = np.clip(applied, space.low, space.high)
            np.testing.assert_array_equal(batch.env_act[t].numpy(), applied)
            self.obs, reward, terminated, truncated, info = self.env.step(applied)
            done = terminated | truncated
            final = self.obs.copy()  # where an episode ended, its true last observation
            for i in np.flatnonzero(done):
                final[i] = info["final_obs"][i]
            np.testing.assert_array_equal(batch.next_obs[t].numpy(), final.astype(np.float32))
            np.testing.assert_array_equal(batch.reward[t].numpy(), reward.astype(np.float32))
            np.testing.assert_array_equal(batch.terminated[t].numpy(), terminated)
            np.testing.assert_array_equal(batch.done[t].numpy(), done)
            self.ret, self.length = self.ret + reward, self.length + 1
            self.hit |= reward > 0
            for i in np.flatnonzero(done):
                ended = (self.ret[i], self.length[i], self.hit[i])
                for into, value in zip(episodes, ended, strict=True):
                    into.append(value.item())
                self.ret[i], self.length[i], self.hit[i] = 0.0, 0, False
        assert (batch.episode_returns, batch.episode_lengths, batch.episode_success) == episodes
        return len(episodes[0])


# (task, keyword arguments, steps of the two collections). MountainCar runs past its
# 500-step time limit; the short track and the low head-angle limit end episodes early.
SAMPLER_CASES = [
    (MOUNTAINCAR, {}, (300, 220)),
    (CARTPOLE, {"x_limit": 0.5}, (120, 80)),
    (HALFCHEETAH, {"head_angle_limit": 0.3}, (40, 30)),
]


@pytest.mark.parametrize(("env_id", "kwargs", "steps"), SAMPLER_CASES, ids=["mc", "cp", "hc"])
def test_the_sampler_steps_each_member_as_gymnasiums_own_vector_env(env_id, kwargs, steps):
    # Each member's copies against gymnasium's SyncVectorEnv of the single task,
    # stepped with the actions the sampler applied: observations, rewards,
    # terminations, ends of episodes and their returns agree exactly (the
    # library's batched environments are meant to equal it bit for bit). The
    # actions are drawn with each member's own generator, to 1e-5 (numpy's float32
    # forward pass against torch's, with torch.tanh against np.tanh).
    n, action_seeds, reset_seeds = 2, [11, 12, 13], [100, 200, 300]
    sampler = StackedSampler(env_id, n, kwargs, action_seeds, reset_seeds)
    space, obs_space = sampler.single_action_space, sampler.single_observation_space
    discrete = isinstance(space, spaces.Discrete)
    policy = policies(obs_space.shape[0], space.n if discrete else space.shape[0], discrete)
    gyms = [
        GymMember(env_id, n, kwargs, r, a) for r, a in zip(reset_seeds, action_seeds, strict=True)
    ]
    ended = 0
    for count in steps:
        for m, batch in enumerate(sampler.collect(policy, count)):
            ended += gyms[m].check(batch, ref.member_params(policy, m), space)
    assert ended >= M, f"only {ended} episodes ended: the test should see resets"
