"""TRPO, PPO, behaviour cloning and the rollout: math against closed forms.

The updates are the engine's, written over a leading member axis; a lone
policy is a stack of one (``StackedPolicy([policy])``, data ``x[None]``)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch.distributions import kl_divergence
from torch.nn.utils import parameters_to_vector

import surprise_lib  # noqa: F401
from surprise_lib.engine.rollout import action_sampler, make_vec_env, numpy_mlp
from surprise_lib.engine.sampler import StackedSampler, stacked_action_sampler
from surprise_lib.learning.bc import CloneSettings, clone_students, imitation_loss
from surprise_lib.learning.policies import CategoricalPolicy, GaussianPolicy, make_policy
from surprise_lib.learning.stacked import MemberAdam, StackedPolicy, take_rows
from surprise_lib.learning.trpo import TRPOSettings, conjugate_gradients, fisher_product, trpo_steps
from surprise_lib.learning.values import gae

torch.set_num_threads(1)


def test_gae_hand_computed():
    """One environment, 4 steps: an episode that terminates after step 1, then
    one cut by the end of the batch (bootstrapped). gamma 0.9, lambda 0.5."""
    g, lam = 0.9, 0.5
    r = torch.tensor([[1.0], [2.0], [0.0], [3.0]])
    v = torch.tensor([[0.5], [1.0], [0.2], [0.4]])
    v_next = torch.tensor([[1.0], [9.0], [0.4], [2.0]])  # 9.0 must be ignored: terminal
    terminated = torch.tensor([[False], [True], [False], [False]])
    done = torch.tensor([[False], [True], [False], [False]])
    adv, ret = gae(r, v, v_next, terminated, done, gamma=g, gae_lambda=lam)
    # By hand: deltas
    d3 = 3.0 + 0.9 * 2.0 - 0.4  # 4.4, bootstrapped from V(s_4) = 2.0
    d2 = 0.0 + 0.9 * 0.4 - 0.2  # 0.16
    d1 = 2.0 + 0.0 - 1.0  # 1.0, terminal: no future value
    d0 = 1.0 + 0.9 * 1.0 - 0.5  # 1.4
    a3 = d3
    a2 = d2 + 0.45 * a3  # 0.16 + 1.98 = 2.14
    a1 = d1  # the episode ended: nothing flows back across it
    a0 = d0 + 0.45 * a1  # 1.4 + 0.45 = 1.85
    expected = torch.tensor([[a0], [a1], [a2], [a3]])
    torch.testing.assert_close(adv, expected)
    torch.testing.assert_close(ret, expected + v)


def test_gae_with_lambda_one_is_monte_carlo_return_minus_value():
    rng = np.random.default_rng(0)
    T = 12
    r = torch.tensor(rng.normal(size=(T, 1)), dtype=torch.float32)
    v = torch.tensor(rng.normal(size=(T, 1)), dtype=torch.float32)
    v_next = torch.roll(v, -1, 0)
    terminated = torch.zeros(T, 1, dtype=torch.bool)
    terminated[-1] = True
    adv, _ = gae(r, v, v_next, terminated, terminated.clone(), gamma=0.95, gae_lambda=1.0)
    discounted = [sum(0.95**k * float(r[t + k]) for k in range(T - t)) for t in range(T)]
    torch.testing.assert_close(adv[:, 0], torch.tensor(discounted) - v[:, 0], rtol=1e-5, atol=1e-5)


def test_conjugate_gradient_matches_linalg_solve():
    gen = torch.Generator().manual_seed(0)
    m = torch.randn(30, 30, generator=gen, dtype=torch.float64)
    a = m @ m.T + 0.5 * torch.eye(30, dtype=torch.float64)
    b = torch.randn(30, generator=gen, dtype=torch.float64)

    def solve(iterations, **kwargs):  # one member: rows of (1, 30)
        return conjugate_gradients(lambda v: v @ a.T, b[None], iterations, **kwargs)[0]

    x = solve(60, tolerance=1e-20)
    torch.testing.assert_close(x, torch.linalg.solve(a, b), rtol=1e-8, atol=1e-8)
    # Ten iterations already give a direction well aligned with the solution.
    x10 = solve(10)
    cos = torch.nn.functional.cosine_similarity(x10, torch.linalg.solve(a, b), dim=0)
    assert cos > 0.9


def fisher_setup(policy, obs):
    params = list(policy.parameters())
    names = [name for name, _ in policy.named_parameters()]
    with torch.no_grad():
        reference = policy(obs)

    def mean_kl(flat):
        # KL(reference || policy with parameters ``flat``), as a function of flat.
        offset, tensors = 0, []
        for p in params:
            tensors.append(flat[offset : offset + p.numel()].view_as(p))
            offset += p.numel()
        out = torch.func.functional_call(policy, dict(zip(names, tensors, strict=True)), (obs,))
        return kl_divergence(reference, out).mean()

    return mean_kl


@pytest.mark.parametrize("discrete", [False, True])
def test_fisher_vector_product_is_the_kl_hessian(discrete):
    """TRPO's curvature: the Hessian of the mean KL at the old parameters,
    compared against torch.autograd.functional.hessian on a tiny policy."""
    torch.manual_seed(0)
    policy = CategoricalPolicy(3, 3, (4,)) if discrete else GaussianPolicy(3, 2, (4,))
    obs = torch.randn(16, 3)
    # The engine's product, as trpo_steps calls it, for a stack of one policy; the
    # Hessian over the stack's parameters, in their order.
    stacked = StackedPolicy([policy])
    mean_kl = fisher_setup(stacked, obs[None])
    theta = parameters_to_vector(stacked.parameters()).detach()
    hessian = torch.autograd.functional.hessian(mean_kl, theta)
    with torch.no_grad():
        old_raw = stacked(obs[None], raw=True)
    v = torch.randn_like(theta)
    hv = fisher_product(stacked, obs[None], old_raw, cg_damping=0.0)(v[None])[0]
    torch.testing.assert_close(hv, hessian @ v, rtol=1e-4, atol=1e-5)
    # Damping adds damping * v, exactly.
    damped = fisher_product(stacked, obs[None], old_raw, cg_damping=0.1)(v[None])[0]
    torch.testing.assert_close(damped, hv + 0.1 * v)


@pytest.mark.parametrize("discrete", [False, True])
@pytest.mark.parametrize("max_kl", [1e-3, 0.01, 0.1])
def test_line_search_never_violates_the_kl_bound(discrete, max_kl):
    for seed in range(4):
        torch.manual_seed(seed)
        policy = CategoricalPolicy(4, 3, (16,)) if discrete else GaussianPolicy(4, 2, (16,))
        obs = torch.randn(256, 4)
        with torch.no_grad():
            old = policy(obs)
            act = old.sample()
        adv = torch.randn(256) * 10 ** (seed - 1)  # advantage scales 0.1 .. 100
        stacked = StackedPolicy([policy])
        stats = trpo_steps(stacked, obs[None], act[None], adv[None], TRPOSettings(max_kl=max_kl))
        stacked.write_member(0, policy)
        with torch.no_grad():
            new = policy(obs)
            kl = kl_divergence(old, new).mean().item()
            after = (torch.exp(new.log_prob(act) - old.log_prob(act)) * adv).mean()
        assert kl <= max_kl * (1 + 1e-6)
        assert stats.kl[0].item() == pytest.approx(kl, rel=1e-4, abs=1e-9)
        if stats.accepted[0]:
            assert after > adv.mean()  # the surrogate improved on the old policy's
            assert kl > 0


def test_rejected_step_restores_the_policy():
    torch.manual_seed(0)
    policy = GaussianPolicy(3, 1, (8,))
    obs = torch.randn(64, 3)
    act = policy(obs).sample()
    stacked = StackedPolicy([policy])
    before = parameters_to_vector(stacked.parameters()).detach().clone()
    # Zero advantages: no step can improve the surrogate.
    stats = trpo_steps(stacked, obs[None], act[None], torch.zeros(1, 64), TRPOSettings())
    assert not stats.accepted[0] and stats.kl[0] == 0
    torch.testing.assert_close(parameters_to_vector(stacked.parameters()), before, rtol=0, atol=0)


@pytest.mark.parametrize("discrete", [False, True])
def test_behaviour_cloning_drives_the_imitation_loss_down(discrete):
    torch.manual_seed(0)
    obs = torch.randn(1000, 4)
    if discrete:
        act = (obs[:, 0] + 0.5 * obs[:, 1] > 0).long()  # a deterministic expert
        student = CategoricalPolicy(4, 2, (32, 32))
    else:
        act = torch.tanh(obs[:, :2] @ torch.tensor([[1.0, -0.5], [0.3, 0.8]]))
        student = GaussianPolicy(4, 2, (32, 32))
    stacked = StackedPolicy([student])
    optimizer = MemberAdam(stacked.parameters(), lr=1e-3)
    generators = [torch.Generator().manual_seed(0)]
    with torch.no_grad():
        start = imitation_loss(student, obs, act).item()
    settings = CloneSettings(minibatches_per_epoch=16, passes=30)
    clone_students(stacked, optimizer, obs[None], act[None], settings, generators)
    stacked.write_member(0, student)
    with torch.no_grad():
        end = imitation_loss(student, obs, act).item()
    assert end < start - 0.5
    if discrete:
        agreement = (student(obs).probs.argmax(-1) == act).float().mean()
        assert agreement > 0.95
    with pytest.raises(ValueError, match="at least one"):
        clone_students(stacked, optimizer, obs[None, :0], act[None, :0], settings, generators)


def test_sampler_batches_are_real_transitions():
    """Every slot holds a transition of the environment: next_obs is what the
    env returned, obs of the next step is next_obs unless the episode ended."""
    sampler = StackedSampler("surprise_lib/CartPoleSwingUp-v0", 3, {"x_limit": 0.5}, [0], [0])
    policy = make_policy(sampler.single_observation_space, sampler.single_action_space, (8,))
    [batch] = sampler.collect(policy, 200)
    assert batch.obs.shape == (200, 3, 5) and batch.act.shape == (200, 3)
    assert batch.done.any(), "a 0.5 m track should end episodes"
    follows = ~batch.done[:-1]
    torch.testing.assert_close(batch.obs[1:][follows], batch.next_obs[:-1][follows])
    # After an episode ended, the next observation is a fresh start (pole down).
    starts = batch.obs[1:][batch.done[:-1]]
    assert (starts[:, 2] < -0.99).all()
    assert len(batch.episode_returns) == int(batch.done.sum())
    assert sampler.total_steps == 600


def test_make_vec_env_uses_our_batched_env_only_for_our_ids():
    from surprise_lib.envs import SparseMountainCarVectorEnv

    assert isinstance(
        make_vec_env("surprise_lib/SparseMountainCar-v0", 2), SparseMountainCarVectorEnv
    )
    assert isinstance(make_vec_env("CartPole-v1", 2), gym.vector.SyncVectorEnv)


def test_numpy_sampler_matches_the_torch_policy():
    """The rollout's numpy fast path: the same forward pass (to float32
    rounding) and actions with the policy's distribution."""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(20000, 3)).astype(np.float32)
    gauss, cat = GaussianPolicy(3, 2, (16, 16)), CategoricalPolicy(3, 3, (16, 16))
    with torch.no_grad():
        gauss.log_std.fill_(-0.5)
        torch.testing.assert_close(
            torch.from_numpy(numpy_mlp(gauss.mean_net)(obs)), gauss.mean_net(torch.from_numpy(obs))
        )
        mean = gauss.mean_net(torch.from_numpy(obs)).numpy()
        probs = cat(torch.from_numpy(obs)).probs.numpy()
    draws = action_sampler(gauss, rng)(obs)
    residual = (draws - mean) / np.exp(-0.5)
    assert abs(residual.mean()) < 0.02 and abs(residual.std() - 1) < 0.02
    actions = action_sampler(cat, rng)(obs)
    assert actions.dtype == np.int64 and set(np.unique(actions)) <= {0, 1, 2}
    # Frequencies of each action match the mean probabilities.
    for k in range(3):
        assert abs((actions == k).mean() - probs[:, k].mean()) < 0.01


@pytest.mark.parametrize("discrete", [False, True])
def test_actions_drawn_up_front_are_those_drawn_step_by_step(discrete):
    """The sampler draws a collection's random numbers before its first step;
    the actions equal those of a draw per member and step with
    ``action_sampler`` bit for bit, and every generator ends where the step-by-
    step draws leave it."""
    torch.manual_seed(0)
    members, n, steps = 3, 2, 40
    make = CategoricalPolicy if discrete else GaussianPolicy
    singles = [make(4, 3, (16, 16)) for _ in range(members)]
    if not discrete:
        with torch.no_grad():
            for k, p in enumerate(singles):
                p.log_std.fill_(-0.3 * k)
    obs = np.random.default_rng(5).normal(size=(steps, members, n, 4)).astype(np.float32)
    up_front = [np.random.default_rng(10 + k) for k in range(members)]
    one_by_one = [np.random.default_rng(10 + k) for k in range(members)]
    draw = stacked_action_sampler(StackedPolicy(singles), up_front, steps, n)
    alone = [action_sampler(p, rng) for p, rng in zip(singles, one_by_one, strict=True)]
    for t in range(steps):
        stacked = draw(obs[t])
        for k in range(members):
            np.testing.assert_allclose(stacked[k], alone[k](obs[t, k]), rtol=1e-5, atol=1e-5)
    for a, b in zip(up_front, one_by_one, strict=True):
        assert a.bit_generator.state == b.bit_generator.state
    with pytest.raises(StopIteration):
        draw(obs[0])  # a sampler draws for the steps it was made for, no more


def test_take_rows_is_advanced_indexing():
    """Rows by index from every member's slice: the numbers of ``t[arange, idx]``,
    for floats and integers, more dimensions, repeated indices and a
    non-contiguous input."""
    g = torch.Generator().manual_seed(0)
    for t in (
        torch.randn(4, 50, 3, generator=g),
        torch.randint(9, (4, 50), generator=g),
        torch.randn(4, 80, 3, generator=g)[:, :50],
    ):
        idx = torch.randint(50, (4, 70), generator=g)
        expected = t[torch.arange(4).unsqueeze(1), idx]
        got = take_rows(t, idx)
        assert got.dtype == expected.dtype and got.is_contiguous()
        torch.testing.assert_close(got, expected, rtol=0, atol=0)


def test_sampler_next_obs_is_the_final_observation_not_the_reset():
    """With SAME_STEP autoreset the env returns the new start state; the batch
    must hold the true last observation of the finished episode instead."""
    sampler = StackedSampler("surprise_lib/CartPoleSwingUp-v0", 2, {"x_limit": 0.3}, [1], [1])
    policy = make_policy(sampler.single_observation_space, sampler.single_action_space, (8,))
    [batch] = sampler.collect(policy, 300)
    ended = batch.next_obs[batch.terminated]
    assert len(ended) > 0
    # Terminated by the track limit: the final cart position is beyond it.
    assert (ended[:, 0].abs() > 0.3).all()


def test_sampler_state_round_trip_continues_exactly():
    """Saving and loading a sampler mid-run gives the same next batch."""
    for env_id in ("surprise_lib/SparseMountainCar-v0", "surprise_lib/SparseHalfCheetah-v0"):
        a = StackedSampler(env_id, 2, {}, [3], [4])
        torch.manual_seed(0)
        policy = make_policy(a.single_observation_space, a.single_action_space, (8,))
        a.collect(policy, 60)
        b = StackedSampler(env_id, 2, {}, [99], [99])
        b.load_state_dict(a.state_dict())
        [batch_a], [batch_b] = a.collect(policy, 600), b.collect(policy, 600)
        for name in ("obs", "act", "next_obs", "reward", "done"):
            torch.testing.assert_close(
                getattr(batch_a, name), getattr(batch_b, name), rtol=0, atol=0
            )
        assert batch_a.episode_returns == batch_b.episode_returns
