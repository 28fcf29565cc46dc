"""sb3-contrib's TRPO and stable-baselines3's PPO set up like ours: the trusted
implementations we compare with.

Chapter 4, the tests and the benchmarks race our TRPO against
``sb3_contrib.TRPO``; the Fidelity page runs ``stable_baselines3.PPO`` on our
cart-pole swing-up beside our PPO baseline (:func:`sb3_ppo_history`). This is
the one place that translates a :class:`~surprise_lib.engine.learners.LearnerSettings`
into their arguments. sb3-contrib and stable-baselines3 are development
dependencies (pinned in ``environment.txt``), imported only when called.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pandas as pd
import torch

from surprise_lib.core import checks
from surprise_lib.engine.learners import LearnerSettings
from surprise_lib.envs import EXPERIMENTS


def _shared(s: LearnerSettings, n_steps: int, seed: int) -> dict[str, Any]:
    """The arguments both learners take alike: rollout length, GAE, networks, seed."""
    return dict(
        n_steps=n_steps,
        gamma=s.gamma,
        gae_lambda=s.gae_lambda,
        policy_kwargs=dict(
            net_arch=dict(pi=list(s.policy_hidden), vf=list(s.value.hidden_sizes)),
            activation_fn=torch.nn.Tanh,
        ),
        device="cpu",
        seed=seed,
    )


def _quiet(model: Any) -> Any:
    """``model`` with a logger that writes nothing: left to itself, each
    ``learn`` call makes an empty ``SB3-<date>`` folder in the temporary folder."""
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def sb3_trpo(
    envs: Any, n_steps: int, settings: LearnerSettings | None = None, seed: int = 0
) -> Any:
    """An ``sb3_contrib.TRPO`` on ``envs`` (a stable-baselines3 VecEnv) with
    ``n_steps`` steps per copy per update and ``settings``' networks, GAE,
    trust region, conjugate gradient, line search and value fit."""
    from sb3_contrib import TRPO

    s = settings if settings is not None else LearnerSettings()
    model = TRPO(
        "MlpPolicy",
        envs,
        learning_rate=s.value.lr,
        batch_size=s.value.minibatch_size,
        cg_max_steps=s.trpo.cg_iterations,
        cg_damping=s.trpo.cg_damping,
        line_search_shrinking_factor=s.trpo.backtrack_ratio,
        line_search_max_iter=s.trpo.max_backtracks,
        n_critic_updates=s.value.passes,
        target_kl=s.trpo.max_kl,
        **_shared(s, n_steps, seed),
    )
    return _quiet(model)


def sb3_ppo(envs: Any, n_steps: int, settings: LearnerSettings | None = None, seed: int = 0) -> Any:
    """A ``stable_baselines3.PPO`` on ``envs`` with ``n_steps`` steps per copy
    per update and ``settings``' networks, GAE and PPO update (learning rate,
    clipping range, epochs, minibatch size). What our PPO does differently
    stays stable-baselines3's own: one Adam for policy and value (value loss
    weight 0.5), gradients clipped to norm 0.5, advantages standardised per
    minibatch, orthogonal initialisation; no entropy bonus in either."""
    from stable_baselines3 import PPO

    s = settings if settings is not None else LearnerSettings()
    model = PPO(
        "MlpPolicy",
        envs,
        learning_rate=s.ppo.lr,
        batch_size=s.ppo.minibatch_size,
        n_epochs=s.ppo.passes,
        clip_range=s.ppo.clip,
        ent_coef=0.0,
        **_shared(s, n_steps, seed),
    )
    return _quiet(model)


def sb3_ppo_history(
    experiment: str = "cartpole",
    seed: int = 0,
    epochs: int = 200,
    batch_size: int = 1000,
    num_envs: int = 2,
    settings: LearnerSettings | None = None,
) -> pd.DataFrame:
    """Train :func:`sb3_ppo` alone on ``experiment``'s Teacher environment and
    return one row per epoch of ``batch_size`` steps, like a run's history:
    ``epoch``, ``teacher_return`` (mean return of the episodes that ended in
    that epoch; NaN if none did) and ``episodes``.
    """
    from stable_baselines3.common.env_util import make_vec_env

    if experiment not in EXPERIMENTS:
        raise ValueError(f"experiment must be one of {', '.join(EXPERIMENTS)}; got {experiment!r}")
    epochs = checks.integer("epochs", epochs)
    batch_size = checks.integer("batch_size", batch_size)
    num_envs = checks.integer("num_envs", num_envs)
    if batch_size % num_envs:
        raise ValueError(f"batch_size ({batch_size}) must be a multiple of num_envs ({num_envs})")
    pair = EXPERIMENTS[experiment]
    envs = make_vec_env(
        pair.env_id, n_envs=num_envs, seed=seed, env_kwargs=dict(pair.teacher_kwargs)
    )
    with warnings.catch_warnings():  # 1000 rows in minibatches of 64 end short, as ours do
        warnings.filterwarnings("ignore", "You have specified a mini-batch size")
        model = sb3_ppo(envs, batch_size // num_envs, settings, seed)
    model.learn(epochs * batch_size)
    ends, returns = [], []
    for monitor in envs.envs:  # each copy is wrapped in a Monitor by make_vec_env
        steps = np.cumsum(monitor.get_episode_lengths())
        # Copy i's k-th step is global step k * num_envs + i of the rollout.
        ends.extend(((steps - 1) * num_envs) // batch_size)
        returns.extend(monitor.get_episode_rewards())
    episodes = pd.DataFrame({"epoch": ends, "teacher_return": returns})
    table = episodes.groupby("epoch").teacher_return.agg(["mean", "size"])
    table = table.reindex(range(epochs)).rename_axis("epoch")
    return pd.DataFrame({"epoch": range(epochs), "teacher_return": table["mean"].to_numpy(),
                         "episodes": table["size"].fillna(0).astype(int).to_numpy()})  # fmt: skip
