"""The Teacher-Student loop: every method and experiment runs, determinism,
configuration errors, and our TRPO against sb3-contrib's on CartPole-v1."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch
from loop_checks import assert_resumes_exactly

from surprise_lib.engine.learners import LearnerSettings
from surprise_lib.engine.teaching import METHODS, BatchLoop, TeachingConfig, run
from surprise_lib.envs import EXPERIMENTS
from surprise_lib.learning.dynamics import DynamicsSettings
from surprise_lib.learning.trpo import TRPOSettings

torch.set_num_threads(1)
TINY = dict(epochs=2, batch_size=100, num_envs=2)
COLUMNS = [
    "epoch", "teacher_env_steps", "wall_time_s", "teacher_return", "student_return",
    "teacher_surprise", "student_surprise", "eta_teacher", "eta_student", "teacher_success_rate",
]  # fmt: skip


def test_defaults_are_the_papers_settings():
    cfg = TeachingConfig(experiment="mountaincar-power", method="ours", seed=0)
    assert (cfg.epochs, cfg.batch_size, cfg.eta0_teacher, cfg.eta0_student) == (
        200,
        1000,
        0.01,
        0.05,
    )
    assert cfg.dynamics.hidden_sizes == (64, 64, 64) and cfg.student.policy_hidden == (64, 64)
    assert cfg.num_envs == 2  # whole 500-step episodes
    cp = TeachingConfig(experiment="cartpole-polemass")
    assert (cp.eta0_teacher, cp.eta0_student, cp.student.policy_hidden) == (
        0.005,
        0.005,
        (128, 128),
    )
    hc = TeachingConfig(experiment="halfcheetah-headangle")
    assert (hc.epochs, hc.batch_size, hc.num_envs, hc.dynamics.hidden_sizes) == (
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
    assert history.teacher_env_steps.tolist() == [100, 200]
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
        ({"teacher": {"trpo": {"max_kl": 0.0}}}, "max_kl"),
        ({"teacher": {"trpo": {"cg_damping": -1.0}}}, "cg_damping"),
        ({"teacher": {"gamma": 1.5}}, "gamma"),
        ({"teacher": {"policy_hidden": ()}}, "policy_hidden"),
        ({"teacher": {"policy_hidden": "64"}}, "policy_hidden"),
        ({"teacher": {"value": {"epochs": 2.5}}}, "epochs"),
        ({"eta_uses_abs": -1}, "eta_uses_abs"),
        ({"kl_samples": 0}, "kl_samples"),
        ({"dynamics": {"log_var_bounds": (0.5, -10.0)}}, "log_var_bounds"),
        ({"dynamics": {"log_var_bounds": (-10.0,)}}, "log_var_bounds"),
        ({"dynamics": {"log_var_bounds": 0.5}}, "log_var_bounds"),
        ({"dynamics": {"lernrate": 0.5}}, "lernrate"),
        ({"student_env_kwargs": {"power": -1.0}}, "power"),
        ({"student_env_kwargs": {"x_limit": 2.0}}, "x_limit"),
        ({"method": "surprise", "eta0_student": 0.05}, "eta0_student"),
        ({"method": "trpo", "eta0_teacher": 0.01}, "intrinsic"),
        ({"seed": -1}, "seed"),
    ],
)
def test_invalid_config_names_field_and_value(kwargs, name):
    with pytest.raises(ValueError, match=name):
        TeachingConfig.from_dict(kwargs)


def test_config_round_trips_through_json():
    cfg = TeachingConfig(
        experiment="cartpole-xlimit",
        method="ours",
        seed=7,
        eta0_student=0.02,
        kl_samples=3,
        student_env_kwargs={"x_limit": 1.8},
        teacher=LearnerSettings(trpo=TRPOSettings(max_kl=0.02)),
        dynamics=DynamicsSettings(predict_delta=True, log_var_bounds=(-4.0, 1.0)),
    )
    again = TeachingConfig.from_json(cfg.to_json())
    assert again == cfg
    assert again.dynamics.log_var_bounds == (-4.0, 1.0)  # a tuple again, not a list
    assert TeachingConfig.from_dict(cfg.to_dict()) == cfg


def test_unknown_or_ill_typed_json_field_is_named():
    data = TeachingConfig().to_dict()
    data["teacher"]["trpo"]["max_kll"] = 0.01
    with pytest.raises(ValueError, match="max_kll"):
        TeachingConfig.from_dict(data)
    data = TeachingConfig().to_dict()
    data["epochs"] = "200"
    with pytest.raises(ValueError, match="epochs"):
        TeachingConfig.from_dict(data)


def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings of a settings class (and its bases), by field name:
    the doc lines tyro shows as each flag's help."""
    import ast
    import dataclasses
    import inspect
    import textwrap

    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if klass is object or not dataclasses.is_dataclass(klass):
            continue
        body = ast.parse(textwrap.dedent(inspect.getsource(klass))).body[0].body
        for node, after in zip(body[:-1], body[1:], strict=True):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)
            ):
                docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def test_every_field_has_a_doc_line():
    import dataclasses

    from surprise_lib.core.settings import Settings

    def walk(cls):
        docs = field_docs(cls)
        for f in dataclasses.fields(cls):
            assert docs.get(f.name), f"{cls.__name__}.{f.name} has no doc line"
            sub = f.type if isinstance(f.type, type) else None
            hint = __import__("typing").get_type_hints(cls)[f.name]
            if isinstance(hint, type) and issubclass(hint, Settings):
                walk(hint)
        return sub

    walk(TeachingConfig)


def test_custom_pair_from_environment_kwargs():
    cfg = TeachingConfig(
        experiment="cartpole", student_env_kwargs={"x_limit": 1.5}, epochs=1, batch_size=100
    )
    loop = BatchLoop([cfg])
    assert loop.student_sampler.envs.x_limit == 1.5
    assert loop.teacher_sampler.envs.x_limit == 3.6


def test_checkpoint_round_trip_is_bit_identical():
    """Four epochs straight equal two, a state_dict round trip through
    torch.save / torch.load(weights_only=True) into a fresh loop, and two more."""
    cfg = TeachingConfig(experiment="mountaincar-power", epochs=4, batch_size=200, kl_samples=1)
    assert_resumes_exactly(cfg, split=2)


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
    from stable_baselines3.common.env_util import make_vec_env

    from surprise_lib.chapters.reference import sb3_trpo
    from surprise_lib.engine.learners import train

    settings = LearnerSettings(trpo=TRPOSettings(cg_damping=0.1))
    ours, theirs = [], []
    for seed in range(3):
        trained, _ = train(
            "CartPole-v1", epochs=20, batch_size=1000, num_envs=2, seed=seed, settings=settings
        )

        def act(obs, policy=trained):
            with torch.no_grad():
                return int(policy(torch.as_tensor(obs)[None]).sample()[0])

        ours.append(evaluate(act, "CartPole-v1", 5, 1000))
        model = sb3_trpo(make_vec_env("CartPole-v1", n_envs=2, seed=seed), 500, settings, seed)
        model.learn(20_000)
        theirs.append(evaluate(lambda o, m=model: int(m.predict(o)[0]), "CartPole-v1", 5, 1000))
    mean_ours, mean_theirs = float(np.mean(ours)), float(np.mean(theirs))
    assert mean_ours > 150 and mean_theirs > 150, (ours, theirs)
    assert mean_ours >= 0.6 * mean_theirs, (ours, theirs)


def test_balancing_teacher_without_student_weight_is_surprise_maximisation():
    """ours with eta0_S = 0 is the surprise baseline, draw for draw: the two
    methods differ in nothing but the Student-surprise term."""
    common = dict(experiment="mountaincar-power", seed=2, epochs=3, batch_size=400)
    ours = run(TeachingConfig(method="ours", eta0_student=0.0, **common), progress=False)
    baseline = run(TeachingConfig(method="surprise", **common), progress=False)
    pd.testing.assert_frame_equal(
        ours.drop(columns="wall_time_s"), baseline.drop(columns="wall_time_s")
    )
    with_term = run(TeachingConfig(method="ours", **common), progress=False)
    assert not with_term.drop(columns="wall_time_s").equals(ours.drop(columns="wall_time_s"))


def test_sb3_ppo_history_is_a_per_epoch_table_of_finished_episodes(tmp_path, monkeypatch):
    """The trusted PPO's history (the Fidelity page's PPO check): one row per
    epoch, each episode counted once, in the epoch in which it ended; nothing
    left in the temporary folder; bad arguments are refused by name."""
    import tempfile

    from surprise_lib.chapters.reference import sb3_ppo_history

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    history = sb3_ppo_history("mountaincar", seed=0, epochs=3, batch_size=1000, num_envs=2)
    assert not list(tmp_path.glob("SB3-*"))  # stable-baselines3's logger made no folder
    assert list(history.columns) == ["epoch", "teacher_return", "episodes"]
    assert history.epoch.tolist() == [0, 1, 2]
    # 500-step episodes and 500 steps per copy per epoch: unless the car reached
    # the flag, each copy ends exactly one episode per epoch.
    assert (history.episodes >= 2).all()
    assert history.teacher_return.between(0, 100).all()
    refusals = {"experiment": ("pendulum", "experiment must be one of"), "epochs": (0, "epochs"),
                "batch_size": (999, r"batch_size \(999\) must be a multiple")}  # fmt: skip
    for name, (value, message) in refusals.items():
        with pytest.raises(ValueError, match=message):
            sb3_ppo_history(**{name: value})


@pytest.mark.parametrize("experiment", ["halfcheetah", "halfcheetah-headangle"])
def test_halfcheetah_history_is_the_same_on_the_batched_env(experiment, monkeypatch):
    """A HalfCheetah run's history is bit for bit the same on the batched
    environment as on gymnasium's SyncVectorEnv of the single environment
    (the path every committed HalfCheetah run took): 3 epochs of 200 steps
    per copy, so episodes cross batches and reach the 500-step time limit,
    and with the head limit the Student's episodes also end early."""
    import functools

    from surprise_lib.engine import sampler
    from surprise_lib.envs import SparseHalfCheetahVectorEnv

    cfg = TeachingConfig(experiment=experiment, seed=0, epochs=3, batch_size=2000, kl_samples=1)
    batched = BatchLoop([cfg])
    assert isinstance(batched.teacher_sampler.envs, SparseHalfCheetahVectorEnv)
    for _ in range(cfg.epochs):
        batched.epoch()
    sync_path = functools.partial(sampler.make_vec_env, batched=False)
    monkeypatch.setattr(sampler, "make_vec_env", sync_path)
    reference = BatchLoop([cfg])
    assert isinstance(reference.student_sampler.envs, gym.vector.SyncVectorEnv)
    for _ in range(cfg.epochs):
        reference.epoch()
    pd.testing.assert_frame_equal(
        batched.histories()[0].drop(columns="wall_time_s"),
        reference.histories()[0].drop(columns="wall_time_s"),
        check_exact=True,
    )
