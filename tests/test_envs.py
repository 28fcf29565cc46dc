"""The sparse-reward environments: physics against gymnasium, rewards, knobs,
errors, rendering, seeding and the batched implementations."""

from __future__ import annotations

import math
import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.classic_control.cartpole import CartPoleEnv
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import surprise_lib  # noqa: F401  (registers the environments)
from surprise_lib.engine.rollout import make_vec_env
from surprise_lib.envs import (
    CARTPOLE,
    HALFCHEETAH,
    HETEROGENEITY,
    MOUNTAINCAR,
    CartPoleSwingUpVectorEnv,
    SparseHalfCheetahVectorEnv,
    SparseMountainCarVectorEnv,
    load_vector_state,
    vector_state,
)
from surprise_lib.envs.cartpole_swingup import cartpole_step

ALL_IDS = [MOUNTAINCAR, CARTPOLE, HALFCHEETAH]


def pumping_action(obs: np.ndarray, rng: np.random.Generator, noise: float) -> np.ndarray:
    """Push along the velocity (reaches the MountainCar goal), plus noise that
    also produces out-of-range forces (clipped by the environment)."""
    jitter = noise * rng.normal() if noise else 0.0
    return np.array([np.sign(obs[1]) * 1.2 + jitter], dtype=np.float32)


# -- MountainCar ---------------------------------------------------------------


@pytest.mark.parametrize("power", [0.0015, 0.001, 0.0007])
def test_mountaincar_matches_gymnasium_step_for_step(power):
    """Same state after every step as gymnasium's MountainCarContinuous-v0 with
    the same power, exactly (bit for bit), through goals, walls and clipping."""
    rng = np.random.default_rng(0)
    goals = walls = 0
    for episode in range(12):
        ours = gym.make(MOUNTAINCAR, power=power)
        ref = gym.make("MountainCarContinuous-v0", max_episode_steps=500)
        ref.unwrapped.power = power
        obs, _ = ours.reset(seed=episode)
        ref_obs, _ = ref.reset(seed=episode)
        np.testing.assert_array_equal(obs, ref_obs)
        noise = [0.0, 0.5, 3.0][episode % 3]
        for _ in range(500):
            act = pumping_action(obs, rng, noise) if episode % 2 else rng.normal(size=1) * 2
            act = act.astype(np.float32)
            obs, reward, term, trunc, _ = ours.step(act)
            ref_obs, ref_reward, ref_term, ref_trunc, _ = ref.step(act)
            np.testing.assert_array_equal(obs, ref_obs)
            assert (term, trunc) == (ref_term, ref_trunc)
            # Sparse: 100 exactly at the goal, nothing else (no action cost).
            assert reward == (100.0 if term else 0.0)
            walls += bool(obs[0] <= -1.2)
            if term or trunc:
                goals += term
                break
    assert goals >= 3, "the pumping policy should reach the goal in several episodes"
    assert walls >= 1, "the left wall (position clamp) should have been hit"


def test_mountaincar_power_changes_the_car():
    """A weaker engine needs longer to pump its way to the goal, and climbs
    less high under the same open-loop push."""
    steps_to_goal, heights = {}, {}
    for power in (0.0015, 0.001, 0.0005):
        env = gym.make(MOUNTAINCAR, power=power)
        obs, _ = env.reset(seed=3)
        steps_to_goal[power] = 500
        for t in range(500):
            obs, _, term, _, _ = env.step(pumping_action(obs, None, noise=0.0))
            if term:
                steps_to_goal[power] = t
                break
        obs, _ = env.reset(seed=3)
        heights[power] = max(env.step(np.ones(1, np.float32))[0][0] for _ in range(30))
    assert steps_to_goal[0.0015] < steps_to_goal[0.001] < steps_to_goal[0.0005] < 499
    assert heights[0.0015] > heights[0.001] > heights[0.0005]


# -- CartPole swing-up ---------------------------------------------------------


def gymnasium_cartpole(pole_mass: float) -> CartPoleEnv:
    """gymnasium's CartPole with its mass parameters set consistently by hand."""
    env = CartPoleEnv()
    env.masspole = pole_mass
    env.total_mass = env.masscart + pole_mass
    env.polemass_length = pole_mass * env.length
    env.theta_threshold_radians = np.inf  # let it fall: we compare physics only
    env.x_threshold = np.inf
    return env


@pytest.mark.parametrize("pole_mass", [0.1, 0.12, 0.5])
def test_cartpole_physics_match_gymnasium(pole_mass):
    """From random states (angles all round the circle), one step of our kernel
    equals gymnasium's CartPole equations with the same masses."""
    rng = np.random.default_rng(1)
    ref = gymnasium_cartpole(pole_mass)
    ref.reset(seed=0)
    states = rng.uniform([-2, -3, -np.pi, -8], [2, 3, np.pi, 8], size=(300, 4))
    actions = rng.integers(0, 2, size=300)
    ours, _, _ = cartpole_step(states, actions, pole_mass, x_limit=10.0)
    for state, action, new in zip(states, actions, ours, strict=True):
        ref.state = state.copy()
        ref.step(int(action))
        expected = np.array(ref.state)
        np.testing.assert_allclose(new[[0, 1, 3]], expected[[0, 1, 3]], rtol=1e-12, atol=1e-12)
        # Same angle modulo a full turn (ours is wrapped to [-pi, pi)).
        assert math.isclose(math.cos(new[2]), math.cos(expected[2]), abs_tol=1e-12)
        assert math.isclose(math.sin(new[2]), math.sin(expected[2]), abs_tol=1e-12)
        assert -np.pi <= new[2] < np.pi


def test_cartpole_pole_mass_recomputes_total_mass():
    """A heavier pole changes the cart's acceleration as real physics says:
    with the pole at rest upright, x_acc = F / (m_cart + m_pole)."""
    for pole_mass in (0.1, 0.3):
        state = np.zeros((1, 4))
        new, _, _ = cartpole_step(state, np.array([1]), pole_mass, x_limit=3.6)
        x_acc = new[0, 1] / 0.02
        # Upright, at rest: theta_acc = -F cos / (l (4/3 - m cos^2 / M) M), and
        # x_acc = F/M - m l theta_acc / M.
        total = 1.0 + pole_mass
        theta_acc = -(10.0 / total) / (0.5 * (4 / 3 - pole_mass / total))
        expected = 10.0 / total - pole_mass * 0.5 * theta_acc / total
        assert math.isclose(x_acc, expected, rel_tol=1e-12)
    env = gym.make(CARTPOLE, pole_mass=0.3).unwrapped
    assert env.total_mass == pytest.approx(1.3) and env.polemass_length == pytest.approx(0.15)


def test_cartpole_start_reward_and_termination():
    env = gym.make(CARTPOLE, x_limit=2.4)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (5,) and obs[2] < -0.99  # cos(theta) ~ -1: hanging down
    # Rewards: inside 12 degrees of upright and on the track -> 1, else 0.
    base = env.unwrapped
    for angle, x, reward, done in [
        (0.0, 0.0, 1.0, False),
        (math.radians(11.0), 1.0, 1.0, False),
        (math.radians(20.0), 0.0, 0.0, False),
        (math.pi, 0.0, 0.0, False),
        (0.0, 2.5, 0.0, True),
    ]:
        base.state = np.array([x, 0.0, angle, 0.0])
        # Push against the pole's fall so it stays inside the tested band.
        _, r, term, _, _ = env.step(0 if angle > 0 else 1)
        assert (r, term) == (reward, done), (angle, x)
    # The angle is wrapped: a pole turned once fully still scores.
    base.state = np.array([0.0, 0.0, 2 * math.pi + 0.01, 0.0])
    _, r, *_ = env.step(0)
    assert r == 1.0 and -math.pi <= base.state[2] < math.pi


# -- HalfCheetah ---------------------------------------------------------------


def test_halfcheetah_dynamics_are_gymnasiums_and_reward_is_sparse():
    ours = gym.make(HALFCHEETAH)
    ref = gym.make("HalfCheetah-v5")
    obs, _ = ours.reset(seed=5)
    ref_obs, _ = ref.reset(seed=5)
    np.testing.assert_array_equal(obs, ref_obs)
    rng = np.random.default_rng(0)
    for _ in range(60):
        act = rng.uniform(-1, 1, size=6).astype(np.float32)
        obs, reward, term, _, info = ours.step(act)
        ref_obs, ref_reward, *_ = ref.step(act)
        np.testing.assert_array_equal(obs, ref_obs)
        assert info["dense_reward"] == ref_reward
        assert reward == float(abs(ours.unwrapped.data.qpos[0]) > 5.0)
        assert not term
    # Far from the origin, either way, the reward is 1.
    base = ours.unwrapped
    for x in (6.0, -6.0, 4.0):
        qpos, qvel = base.data.qpos.copy(), base.data.qvel.copy() * 0
        qpos[0] = x
        base.set_state(qpos, qvel)
        _, reward, *_ = ours.step(np.zeros(6, dtype=np.float32))
        assert reward == (1.0 if abs(x) > 5 else 0.0)


def test_halfcheetah_vime_variant_rewards_forward_only_at_a_finer_step():
    """forward_only pays only ahead of x = 5; frame_skip sets the step length."""
    env = gym.make(HALFCHEETAH, forward_only=True, frame_skip=1.0)  # as the command line gives it
    env.reset(seed=0)
    base = env.unwrapped
    assert base.frame_skip == 1 and base.dt == pytest.approx(0.01)
    assert gym.make(HALFCHEETAH).unwrapped.dt == pytest.approx(0.05)
    for x, expect in [(6.0, 1.0), (-6.0, 0.0), (4.0, 0.0)]:
        qpos = base.data.qpos.copy()
        qpos[0] = x
        base.set_state(qpos, base.data.qvel.copy() * 0)
        assert env.step(np.zeros(6, dtype=np.float32))[1] == expect
    # One step at frame skip 5 is five steps at frame skip 1.
    fine, coarse = gym.make(HALFCHEETAH, frame_skip=1), gym.make(HALFCHEETAH, frame_skip=5.0)
    fine.reset(seed=3), coarse.reset(seed=3)
    act = np.full(6, 0.5, dtype=np.float32)
    for _ in range(5):
        fine_obs = fine.step(act)[0]
    np.testing.assert_allclose(fine_obs, coarse.step(act)[0], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"forward_only": "yes"}, "forward_only must be True or False, got 'yes'"),
        ({"frame_skip": 0}, "frame_skip must be an integer >= 1, got 0"),
        ({"frame_skip": 2.5}, "frame_skip must be an integer >= 1, got 2.5"),
    ],
)
def test_halfcheetah_bad_variant_is_refused(kwargs, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        gym.make(HALFCHEETAH, **kwargs)


def test_halfcheetah_head_angle_limit_terminates():
    for limit, expect in [(1.0, True), (None, False)]:
        env = gym.make(HALFCHEETAH, head_angle_limit=limit)
        env.reset(seed=0)
        base = env.unwrapped
        qpos = base.data.qpos.copy()
        qpos[2] = 1.3  # tipped over beyond 1 rad
        base.set_state(qpos, base.data.qvel.copy())
        _, _, term, _, info = env.step(np.zeros(6, dtype=np.float32))
        assert term is expect
        assert abs(info["torso_pitch"]) > 1.0


# -- common behaviour ------------------------------------------------------------


@pytest.mark.filterwarnings("ignore:.*Box observation space m.* value is .?infinity")
@pytest.mark.parametrize("env_id", ALL_IDS)
def test_env_checker_passes(env_id):
    # Velocities are unbounded, so the checker's warning about infinite bounds is expected.
    check_env(gym.make(env_id).unwrapped, skip_render_check=True)


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_episode_length_and_seeded_reset(env_id):
    env = gym.make(env_id)
    assert env.spec.max_episode_steps == 500
    first, _ = env.reset(seed=11)
    env.reset(seed=12)
    again, _ = env.reset(seed=11)
    np.testing.assert_array_equal(first, again)
    other, _ = env.reset(seed=12)
    assert not np.array_equal(first, other)


def test_classic_episode_truncates_at_500():
    env = gym.make(CARTPOLE, x_limit=100.0)
    env.reset(seed=0)
    for t in range(1, 501):
        _, _, term, trunc, _ = env.step(t % 2)
        assert not term
        if trunc:
            break
    assert t == 500 and trunc


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_rgb_array_render_works_headless(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    frame = env.render()
    env.close()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 5, "the frame should show something, not a flat colour"


BAD_PARAMETERS = [
    (MOUNTAINCAR, {"power": 0.0}, "power"),
    (MOUNTAINCAR, {"power": -1e-3}, "power"),
    (MOUNTAINCAR, {"power": float("nan")}, "power"),
    (MOUNTAINCAR, {"power": "strong"}, "power"),
    (CARTPOLE, {"pole_mass": 0}, "pole_mass"),
    (CARTPOLE, {"pole_mass": -0.1}, "pole_mass"),
    (CARTPOLE, {"x_limit": 0.0}, "x_limit"),
    (CARTPOLE, {"x_limit": float("inf")}, "x_limit"),
    (HALFCHEETAH, {"head_angle_limit": -1.0}, "head_angle_limit"),
    (HALFCHEETAH, {"head_angle_limit": float("nan")}, "head_angle_limit"),
    (MOUNTAINCAR, {"powr": 0.001}, "powr"),
    (CARTPOLE, {"pole_length": 1.0}, "pole_length"),
    (HALFCHEETAH, {"angle_limit": 1.0}, "angle_limit"),
]


@pytest.mark.parametrize(("env_id", "kwargs", "name"), BAD_PARAMETERS)
def test_invalid_parameters_raise_value_error_naming_them(env_id, kwargs, name):
    with pytest.raises(ValueError, match=name) as excinfo:
        gym.make(env_id, **kwargs)
    message = str(excinfo.value)
    value = next(iter(kwargs.values()))
    assert repr(value) in message or "allowed" in message


@pytest.mark.parametrize(("env_id", "kwargs", "name"), BAD_PARAMETERS)
def test_invalid_parameters_raise_in_the_batched_envs_too(env_id, kwargs, name):
    with pytest.raises(ValueError, match=name):
        gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point", **kwargs)


def test_heterogeneity_pairs():
    assert set(HETEROGENEITY) >= {
        "mountaincar-power",
        "cartpole-xlimit",
        "cartpole-polemass",
        "halfcheetah-headangle",
        "cartpole-xlimit-code",
    }
    teacher, student, env_id = HETEROGENEITY["mountaincar-power"]
    assert env_id == MOUNTAINCAR and student["power"] < teacher["power"]
    assert HETEROGENEITY["cartpole-xlimit"].student_kwargs["x_limit"] == 2.4
    assert HETEROGENEITY["cartpole-xlimit-code"].teacher_kwargs["x_limit"] == 2.4
    assert HETEROGENEITY["cartpole-polemass"].student_kwargs["pole_mass"] == 0.12
    assert HETEROGENEITY["halfcheetah-headangle"].student_kwargs["head_angle_limit"] == 1.0
    for name, (teacher, student, env_id) in HETEROGENEITY.items():
        t, s = gym.make(env_id, **teacher), gym.make(env_id, **student)
        assert t.observation_space == s.observation_space, name
        assert t.action_space == s.action_space, name
    with pytest.raises(TypeError):
        HETEROGENEITY["mountaincar-power"].student_kwargs["power"] = 1.0  # read-only


# -- batched environments ---------------------------------------------------------


def test_make_vec_returns_the_batched_envs():
    mc = gym.make_vec(MOUNTAINCAR, num_envs=3, vectorization_mode="vector_entry_point")
    cp = gym.make_vec(CARTPOLE, num_envs=3, vectorization_mode="vector_entry_point", x_limit=2.4)
    assert isinstance(mc, SparseMountainCarVectorEnv) and mc.max_episode_steps == 500
    assert isinstance(cp, CartPoleSwingUpVectorEnv) and cp.x_limit == 2.4
    assert mc.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP


def policy_actions(env_id, obs, rng, step):
    if env_id == MOUNTAINCAR:
        # Mostly pumping (many goals), sometimes random and out of range.
        pump = (np.sign(obs[:, 1]) * 1.1).astype(np.float32)
        rand = rng.normal(size=len(obs)).astype(np.float32) * 2
        # Even-numbered cars pump (goals), odd ones act at random (time limits).
        return np.where(np.arange(len(obs)) % 2 == 0, pump, rand)[:, None]
    return rng.integers(0, 2, size=len(obs))


@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [
        (MOUNTAINCAR, {"power": 0.0015}),
        (MOUNTAINCAR, {"power": 0.001}),
        # A short track so carts leave it often (terminations mid-episode).
        (CARTPOLE, {"x_limit": 0.3}),
        (CARTPOLE, {"x_limit": 3.6, "pole_mass": 0.12}),
    ],
)
@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_batched_env_equals_sync_vector_env(env_id, kwargs, mode):
    """Same start states, observations, rewards, terminations and truncations
    (and, with SAME_STEP, final observations) as gymnasium's SyncVectorEnv of
    single environments, step for step, across autoresets (goal, track limit
    and time limit), in both autoreset modes."""
    n, steps = 5, 700
    ours = gym.make_vec(
        env_id,
        num_envs=n,
        vectorization_mode="vector_entry_point",
        max_episode_steps=120,
        autoreset_mode=mode,
        **kwargs,
    )
    ref = gym.make_vec(
        env_id,
        num_envs=n,
        vectorization_mode="sync",
        max_episode_steps=120,
        vector_kwargs={"autoreset_mode": mode},
        **kwargs,
    )
    assert ours.metadata["autoreset_mode"] == mode
    obs, _ = ours.reset(seed=42)
    ref_obs, _ = ref.reset(seed=42)
    np.testing.assert_array_equal(obs, ref_obs)
    rng = np.random.default_rng(7)
    events = {"term": 0, "trunc": 0, "reward": 0}
    for step in range(steps):
        act = policy_actions(env_id, obs, rng, step)
        obs, rew, term, trunc, info = ours.step(act)
        ref_obs, ref_rew, ref_term, ref_trunc, ref_info = ref.step(act)
        np.testing.assert_array_equal(obs, ref_obs, err_msg=f"step {step}")
        if mode == AutoresetMode.SAME_STEP and (term | trunc).any():
            done = term | trunc
            np.testing.assert_array_equal(info["_final_obs"], ref_info["_final_obs"])
            np.testing.assert_array_equal(
                info["final_obs"][done], np.stack(ref_info["final_obs"][done])
            )
        np.testing.assert_array_equal(rew, ref_rew)
        np.testing.assert_array_equal(term, ref_term)
        np.testing.assert_array_equal(trunc, ref_trunc)
        events["term"] += term.sum()
        events["trunc"] += trunc.sum()
        events["reward"] += (rew > 0).sum()
        if step == 300:  # reseeding mid-run must agree too
            obs, _ = ours.reset(seed=[1, 2, 3, 4, 5])
            ref_obs, _ = ref.reset(seed=[1, 2, 3, 4, 5])
            np.testing.assert_array_equal(obs, ref_obs)
    assert events["term"] > 0 and events["trunc"] > 0, events
    if env_id == MOUNTAINCAR:
        assert events["reward"] > 0


def test_batched_env_rejects_bad_actions_and_step_before_reset():
    env = gym.make_vec(MOUNTAINCAR, num_envs=4, vectorization_mode="vector_entry_point")
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros((4, 1)))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(4, 1\)"):
        env.step(np.zeros((3, 1)))
    cp = gym.make_vec(CARTPOLE, num_envs=2, vectorization_mode="vector_entry_point")
    cp.reset(seed=0)
    with pytest.raises(ValueError, match="0 or 1"):
        cp.step(np.array([0, 2]))
    with pytest.raises(ValueError, match="num_envs"):
        gym.make_vec(CARTPOLE, num_envs=0, vectorization_mode="vector_entry_point")
    with pytest.raises(ValueError, match="autoreset_mode"):
        gym.make_vec(
            CARTPOLE, num_envs=2, vectorization_mode="vector_entry_point", autoreset_mode="later"
        )


def test_cartpole_raw_angle_changes_only_what_counts_as_upright():
    """raw_angle=True (the authors' test): the same physics and observations,
    but a pole upright after a turn the other way (angle -2 pi) earns nothing."""
    wrapped = gym.make(CARTPOLE, raw_angle=False).unwrapped
    raw = gym.make(CARTPOLE, raw_angle=True).unwrapped
    obs_w, _ = wrapped.reset(seed=4)
    obs_r, _ = raw.reset(seed=4)
    np.testing.assert_array_equal(obs_w, obs_r)  # the same pose: pi and -pi
    assert -np.pi - 0.05 <= raw.state[2] <= -np.pi + 0.05
    rng = np.random.default_rng(0)
    for _ in range(300):
        action = int(rng.integers(2))
        step_w, step_r = wrapped.step(action), raw.step(action)
        np.testing.assert_allclose(step_w[0], step_r[0], atol=1e-5)
        assert step_w[2] == step_r[2]  # termination: the cart's position only
    # Upright after swinging up the other way, and after one full turn.
    for theta, expected in ((0.05, 1.0), (-2 * np.pi + 0.05, 0.0), (2 * np.pi - 0.05, 0.0)):
        state = np.array([[0.0, 0.0, theta, 0.0]])
        _, r_raw, _ = cartpole_step(state, np.array([1]), 0.1, 3.6, raw_angle=True)
        _, r_wrapped, _ = cartpole_step(state, np.array([1]), 0.1, 3.6)
        assert (r_raw[0], r_wrapped[0]) == (expected, 1.0), theta
    vector = CartPoleSwingUpVectorEnv(2, raw_angle=True)
    assert vector.raw_angle
    with pytest.raises(ValueError, match="raw_angle must be True or False, got 1"):
        gym.make(CARTPOLE, raw_angle=1)


# -- batched HalfCheetah -----------------------------------------------------------


def cheetah_actions(rng: np.random.Generator, n: int, step: int) -> np.ndarray:
    """Even copies run a 2.5 Hz sine gait (it carries the cheetah beyond 5 m,
    where the reward is paid, and sometimes flips it), odd ones act at random."""
    phases = np.arange(6)
    gait = np.sin(2 * np.pi * 2.5 * 0.05 * step + phases)
    rand = rng.uniform(-1, 1, size=(n, 6))
    return np.where((np.arange(n) % 2 == 0)[:, None], gait, rand).astype(np.float32)


def assert_same_info(ours: dict, ref: dict, where: str) -> None:
    """The same keys, masks, dtypes and values as SyncVectorEnv's info."""
    assert set(ours) == set(ref), (where, sorted(set(ours) ^ set(ref)))
    for key, value in ref.items():
        if key == "final_obs":
            mask = ref["_final_obs"]
            np.testing.assert_array_equal(ours[key][mask], np.stack(value[mask]), err_msg=where)
        elif isinstance(value, dict):
            assert_same_info(ours[key], value, f"{where}, {key}")
        else:
            assert ours[key].dtype == value.dtype, (where, key)
            np.testing.assert_array_equal(ours[key], value, err_msg=f"{where}, {key}")


@pytest.mark.parametrize(
    "kwargs",
    [
        {"head_angle_limit": 1.0},  # the paper's Student: torso-limit terminations
        {},  # no limit: the gait reaches the reward
        {"forward_only": True},
        {"frame_skip": 1, "head_angle_limit": 0.6, "reset_noise_scale": 0.3},
    ],
)
@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_batched_halfcheetah_equals_sync_vector_env(kwargs, mode):
    """Bit for bit the trajectory of gymnasium's SyncVectorEnv of the single
    environment: start states, observations, rewards, terminations,
    truncations and every info entry (final observations included), over
    several episodes per copy with head-angle terminations and time limits,
    a reseed mid-run, in both autoreset modes."""
    n, steps = 4, 500
    common = {"num_envs": n, "max_episode_steps": 150, **kwargs}
    ours = gym.make_vec(
        HALFCHEETAH, vectorization_mode="vector_entry_point", autoreset_mode=mode, **common
    )
    ref = gym.make_vec(
        HALFCHEETAH, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode}, **common
    )
    assert isinstance(ours, SparseHalfCheetahVectorEnv)
    assert ours.observation_space == ref.observation_space
    assert ours.action_space == ref.action_space
    obs, info = ours.reset(seed=42)
    ref_obs, ref_info = ref.reset(seed=42)
    np.testing.assert_array_equal(obs, ref_obs)
    assert_same_info(info, ref_info, "reset")
    rng = np.random.default_rng(7)
    events = {"term": 0, "trunc": 0, "reward": 0}
    for step in range(steps):
        act = cheetah_actions(rng, n, step)
        obs, rew, term, trunc, info = ours.step(act)
        ref_obs, ref_rew, ref_term, ref_trunc, ref_info = ref.step(act)
        # Equal to 1e-10 is what the issue asks; they are in fact identical.
        np.testing.assert_array_equal(obs, ref_obs, err_msg=f"step {step}")
        np.testing.assert_array_equal(rew, ref_rew)
        np.testing.assert_array_equal(term, ref_term)
        np.testing.assert_array_equal(trunc, ref_trunc)
        assert_same_info(info, ref_info, f"step {step}")
        events["term"] += term.sum()
        events["trunc"] += trunc.sum()
        events["reward"] += (rew > 0).sum()
        if step == 320:
            obs, info = ours.reset(seed=[5, 6, 7, 8])
            ref_obs, ref_info = ref.reset(seed=[5, 6, 7, 8])
            np.testing.assert_array_equal(obs, ref_obs)
            assert_same_info(info, ref_info, "reseed")
    assert events["trunc"] > 0, events
    if "head_angle_limit" in kwargs:
        assert events["term"] > 0, events
    else:
        assert events["term"] == 0
    if not kwargs:
        assert events["reward"] > 0, events


def test_batched_halfcheetah_knobs_reach_the_physics():
    env = gym.make_vec(
        HALFCHEETAH,
        num_envs=2,
        vectorization_mode="vector_entry_point",
        head_angle_limit=0.7,
        forward_only=True,
        frame_skip=2.0,
        reset_noise_scale=0.2,
    )
    assert (env.head_angle_limit, env.forward_only, env.frame_skip) == (0.7, True, 2)
    assert env.reset_noise_scale == 0.2 and env.dt == pytest.approx(0.02)
    assert env.max_episode_steps == 500


def test_batched_halfcheetah_refuses_bad_input_as_the_single_env_does():
    """Bad knobs: the single environment's messages. A wrong action shape and
    NaN or infinite actions: a ValueError from both. No rendering."""
    for kwargs, message in [
        ({"forward_only": "yes"}, "forward_only must be True or False, got 'yes'"),
        ({"frame_skip": 2.5}, "frame_skip must be an integer >= 1, got 2.5"),
        ({"reset_noise_scale": 0.0}, "reset_noise_scale must be a finite number > 0, got 0.0"),
        ({"head_angle_limit": -1.0}, "head_angle_limit must be None (no limit) or a finite"),
    ]:
        for make in (
            lambda kw: gym.make(HALFCHEETAH, **kw),
            lambda kw: gym.make_vec(HALFCHEETAH, 2, vectorization_mode="vector_entry_point", **kw),
        ):
            with pytest.raises(ValueError, match=re.escape(message)):
                make(kwargs)
    single = gym.make(HALFCHEETAH)
    single.reset(seed=0)
    batched = gym.make_vec(HALFCHEETAH, num_envs=3, vectorization_mode="vector_entry_point")
    with pytest.raises(RuntimeError, match="reset"):
        batched.step(np.zeros((3, 6), dtype=np.float32))
    batched.reset(seed=0)
    with pytest.raises(ValueError, match=r"\(6,\)"):
        single.step(np.zeros(5, dtype=np.float32))
    for shape in [(3, 5), (2, 6), (18,)]:
        with pytest.raises(ValueError, match=re.escape("shape (3, 6) (one row of 6 torques")):
            batched.step(np.zeros(shape, dtype=np.float32))
    for bad in (np.nan, np.inf):
        action = np.zeros(6, dtype=np.float32)
        action[2] = bad
        with pytest.raises(ValueError, match="actions must be finite numbers"):
            single.step(action)
        with pytest.raises(ValueError, match="actions must be finite numbers"):
            batched.step(np.stack([np.zeros(6, np.float32), action, action]))
    with pytest.raises(ValueError, match="render_mode='rgb_array'.*allowed: None"):
        gym.make_vec(
            HALFCHEETAH,
            num_envs=2,
            vectorization_mode="vector_entry_point",
            render_mode="rgb_array",
        )
    with pytest.raises(ValueError, match="width"):
        gym.make_vec(HALFCHEETAH, num_envs=2, vectorization_mode="vector_entry_point", width=64)


def test_make_vec_env_takes_the_batched_halfcheetah_unless_told_not_to():
    assert isinstance(make_vec_env(HALFCHEETAH, 2), SparseHalfCheetahVectorEnv)
    assert isinstance(make_vec_env(HALFCHEETAH, 2, batched=False), gym.vector.SyncVectorEnv)
    with pytest.raises(ValueError, match="batched must be True or False, got 'no'"):
        make_vec_env(HALFCHEETAH, 2, batched="no")


def _run(envs, actions):
    return [envs.step(a)[:4] for a in actions]


@pytest.mark.parametrize("source", ["batched", "sync"])
def test_batched_halfcheetah_continues_exactly_from_a_saved_state(source):
    """vector_state / load_vector_state: the batched env continues bit for bit
    from its own saved state, and from a SyncVectorEnv's (checkpoints written
    before HalfCheetah was batched) as that env itself would."""
    kwargs = {"head_angle_limit": 1.0, "max_episode_steps": 40}
    first = make_vec_env(HALFCHEETAH, 3, batched=source == "batched", **kwargs)
    first.reset(seed=1)
    rng = np.random.default_rng(0)
    _run(first, [cheetah_actions(rng, 3, t) for t in range(55)])
    saved = vector_state(first)
    assert saved["kind"] == source
    resumed = make_vec_env(HALFCHEETAH, 3, **kwargs)
    resumed.reset(seed=99)
    load_vector_state(resumed, saved)
    actions = [cheetah_actions(rng, 3, t) for t in range(100)]
    for ours, ref in zip(_run(resumed, actions), _run(first, actions), strict=True):
        for a, b in zip(ours, ref, strict=True):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("x_limit", [1.2, 2.4, 3.6])
def test_a_cart_at_the_end_of_its_track_is_drawn_whole(x_limit):
    """The picture reaches past the track's ends by a pole length, so the cart and
    its pole stay inside it even at |x| = x_limit (the physics still end there)."""
    env = gym.make("surprise_lib/CartPoleSwingUp-v0", x_limit=x_limit, render_mode="rgb_array")
    env.reset(seed=0)
    for side in (1, -1):
        env.unwrapped.state = np.array([side * x_limit, 0.0, side * np.pi / 2, 0.0])
        image = env.render()
        # The cart: columns with a tall run of black (the track is a one-pixel line).
        cart = np.flatnonzero((image[:, :, 0] < 100).sum(axis=0) >= 10)
        assert cart.size and cart.min() > 0 and cart.max() < image.shape[1] - 1, (x_limit, side)
    assert env.unwrapped.x_limit == x_limit
