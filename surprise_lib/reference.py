"""sb3-contrib's TRPO set up like ours: the trusted implementation we compare with.

Chapter 4, the tests and the benchmarks race our TRPO against
``sb3_contrib.TRPO``; this is the one place that translates a
:class:`~surprise_lib.agent.LearnerSettings` into its arguments. sb3-contrib
and stable-baselines3 are development dependencies (pinned in
``environment.txt``), imported only when this is called.
"""

from __future__ import annotations

from typing import Any

import torch

from surprise_lib.agent import LearnerSettings


def sb3_trpo(
    envs: Any, n_steps: int, settings: LearnerSettings | None = None, seed: int = 0
) -> Any:
    """An ``sb3_contrib.TRPO`` on ``envs`` (a stable-baselines3 VecEnv) with
    ``n_steps`` steps per copy per update and ``settings``' networks, GAE,
    trust region, conjugate gradient, line search and value fit."""
    from sb3_contrib import TRPO

    s = settings if settings is not None else LearnerSettings()
    return TRPO(
        "MlpPolicy",
        envs,
        learning_rate=s.value.lr,
        n_steps=n_steps,
        batch_size=s.value.minibatch_size,
        gamma=s.gamma,
        gae_lambda=s.gae_lambda,
        cg_max_steps=s.trpo.cg_iterations,
        cg_damping=s.trpo.cg_damping,
        line_search_shrinking_factor=s.trpo.backtrack_ratio,
        line_search_max_iter=s.trpo.max_backtracks,
        n_critic_updates=s.value.epochs,
        target_kl=s.trpo.max_kl,
        policy_kwargs=dict(
            net_arch=dict(pi=list(s.policy_hidden), vf=list(s.value.hidden_sizes)),
            activation_fn=torch.nn.Tanh,
        ),
        device="cpu",
        seed=seed,
    )
