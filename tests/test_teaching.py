"""The Teacher-Student loop: every method and experiment runs, determinism,
configuration errors, and our TRPO against sb3-contrib's on CartPole-v1."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import torch

from surprise_lib.teaching import EXPERIMENTS, METHODS, TeachingConfig, run

torch.set_num_threads(1)
TINY = dict(epochs=2, batch_size=100, num_envs=2)
COLUMNS = [
    "epoch", "env_steps", "wall_time_s", "teacher_return", "student_return", "teacher_surprise",
    "student_surprise", "eta_teacher", "eta_student", "success_rate",
]  # fmt: skip


def test_defaults_are_the_papers_settings():
    cfg = TeachingConfig(experiment="mountaincar-power", method="ours", seed=0)
    assert (cfg.epochs, cfg.batch_size, cfg.eta0_teacher, cfg.eta0_student) == (
        200,
        1000,
        0.01,
        0.05,
    )
    assert cfg.dynamics_hidden == (64, 64, 64) and cfg.student_hidden == (64, 64)
    assert cfg.num_envs == 2  # whole 500-step episodes
    cp = TeachingConfig(experiment="cartpole-polemass")
    assert (cp.eta0_teacher, cp.eta0_student, cp.student_hidden) == (0.005, 0.005, (128, 128))
    hc = TeachingConfig(experiment="halfcheetah-headangle")
    assert (hc.epochs, hc.batch_size, hc.num_envs, hc.dynamics_hidden) == (
        1000,
        5000,
        10,
        (256,) * 3,
    )
    assert TeachingConfig(experiment="mountaincar", method="surprise").eta0_student == 0.0
    assert TeachingConfig(experiment="mountaincar", method="trpo").eta0_teacher == 0.0
    with pytest.raises(dataclasses_frozen_error()):
        cfg.seed = 3


def dataclasses_frozen_error():
    import dataclasses

    return dataclasses.FrozenInstanceError


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_every_method_and_experiment_runs(experiment, method):
    history = run(
        TeachingConfig(experiment=experiment, method=method, seed=1, **TINY), progress=False
    )
    assert isinstance(history, pd.DataFrame) and len(history) == 2
    assert set(COLUMNS) <= set(history.columns)
    assert history.env_steps.tolist() == [100, 200]
    assert history.wall_time_s.is_monotonic_increasing
    if method in ("ours", "surprise"):
        assert history.teacher_surprise.notna().all() and history.eta_teacher.notna().all()
        assert history.student_surprise.iloc[1] >= 0  # a KL
        assert history.student_env_steps.iloc[-1] == 200
    else:
        assert history.teacher_surprise.isna().all() and history.student_return.isna().all()
    if method == "surprise":
        assert (history.eta_student == 0).all()


def test_same_seed_same_history():
    cfg = TeachingConfig(
        experiment="cartpole-xlimit", method="ours", seed=3, epochs=3, batch_size=200
    )
    first = run(cfg, progress=False).drop(columns="wall_time_s")
    second = run(cfg, progress=False).drop(columns="wall_time_s")
    pd.testing.assert_frame_equal(first, second)
    other = run(
        TeachingConfig(
            experiment="cartpole-xlimit", method="ours", seed=4, epochs=3, batch_size=200
        ),
        progress=False,
    ).drop(columns="wall_time_s")
    assert not first.equals(other)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"experiment": "moutaincar"}, "experiment"),
        ({"method": "greedy"}, "method"),
        ({"eta0_teacher": -0.1}, "eta0_teacher"),
        ({"eta0_student": float("nan")}, "eta0_student"),
        ({"epochs": 0}, "epochs"),
        ({"batch_size": 1001}, "batch_size"),
        ({"max_kl": 0.0}, "max_kl"),
        ({"cg_damping": -1.0}, "cg_damping"),
        ({"gamma": 1.5}, "gamma"),
        ({"teacher_hidden": ()}, "teacher_hidden"),
        ({"kl_samples": 0}, "kl_samples"),
        ({"dynamics_log_var_bounds": (0.5, -10.0)}, "dynamics_log_var_bounds"),
        ({"dynamics_log_var_bounds": (-10.0,)}, "dynamics_log_var_bounds"),
        ({"dynamics_log_var_bounds": 0.5}, "dynamics_log_var_bounds"),
        ({"method": "surprise", "eta0_student": 0.05}, "eta0_student"),
        ({"method": "trpo", "eta0_teacher": 0.01}, "intrinsic"),
        ({"seed": -1}, "seed"),
    ],
)
def test_invalid_config_names_field_and_value(kwargs, name):
    with pytest.raises(ValueError, match=name):
        TeachingConfig(**kwargs)


def test_run_rejects_a_non_config():
    with pytest.raises(TypeError, match="TeachingConfig"):
        run({"experiment": "mountaincar"})


def evaluate(act, env_id: str, episodes: int, seed: int) -> float:
    import gymnasium as gym

    env = gym.make(env_id)
    total = 0.0
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        done = False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(act(obs))
            total += reward
            done = terminated or truncated
    return total / episodes


@pytest.mark.filterwarnings("ignore:You have specified a mini-batch size")
def test_our_trpo_matches_sb3_contrib_on_cartpole():
    """Same budget (20 updates of 1000 steps), same networks and settings
    (including sb3-contrib's Fisher damping of 0.1; with garage's 1e-5 our TRPO
    learns CartPole-v1 more slowly, as chapter 4 shows), 3 seeds each; final
    stochastic policies evaluated on the same 5 episodes.
    Tolerance: both clearly learn (mean > 150, random play scores ~22), and our
    mean is at least 60% of sb3-contrib's."""
    from sb3_contrib import TRPO
    from stable_baselines3.common.env_util import make_vec_env

    from surprise_lib.agent import train

    ours, theirs = [], []
    for seed in range(3):
        learner, _ = train(
            "CartPole-v1", epochs=20, batch_size=1000, num_envs=2, seed=seed, damping=0.1
        )

        def act(obs, policy=learner.policy):
            with torch.no_grad():
                return int(policy(torch.as_tensor(obs)[None]).sample()[0])

        ours.append(evaluate(act, "CartPole-v1", 5, 1000))
        model = TRPO(
            "MlpPolicy",
            make_vec_env("CartPole-v1", n_envs=2, seed=seed),
            learning_rate=2.5e-4,
            n_steps=500,
            batch_size=64,
            gae_lambda=0.98,
            cg_max_steps=10,
            line_search_max_iter=15,
            target_kl=0.01,
            policy_kwargs=dict(net_arch=[128, 128], activation_fn=torch.nn.Tanh),
            device="cpu",
            seed=seed,
        )
        model.learn(20_000)
        theirs.append(evaluate(lambda o, m=model: int(m.predict(o)[0]), "CartPole-v1", 5, 1000))
    mean_ours, mean_theirs = float(np.mean(ours)), float(np.mean(theirs))
    assert mean_ours > 150 and mean_theirs > 150, (ours, theirs)
    assert mean_ours >= 0.6 * mean_theirs, (ours, theirs)
    assert math.isfinite(mean_ours)
