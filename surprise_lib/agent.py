"""A reinforcement learner: a policy, a value function and their update.

:class:`PolicyLearner` turns a :class:`~surprise_lib.rollout.Batch` (plus an
optional intrinsic reward per transition) into advantages with GAE, updates
the policy with TRPO or PPO and then refits the value function on the GAE
returns. The Teacher of the paper is one of these; so are the TRPO and PPO
baselines.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
import pandas as pd
import torch
from gymnasium import spaces
from tqdm.auto import tqdm

from surprise_lib.policies import ValueFunction, make_policy
from surprise_lib.ppo import ppo_step
from surprise_lib.rollout import Batch, Sampler, make_vec_env
from surprise_lib.trpo import centre, fit_value_function, gae, trpo_step


class PolicyLearner:
    """Policy + value function updated by ``algorithm`` ("trpo" or "ppo").

    Keyword arguments are the algorithm's settings (see :mod:`surprise_lib.trpo`
    and :mod:`surprise_lib.ppo` for their meaning); defaults are the paper's.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        algorithm: str = "trpo",
        policy_hidden: Sequence[int] = (128, 128),
        value_hidden: Sequence[int] = (128, 128),
        gamma: float = 0.99,
        gae_lambda: float = 0.98,
        max_kl: float = 0.01,
        cg_iterations: int = 10,
        backtrack_ratio: float = 0.8,
        max_backtracks: int = 15,
        damping: float = 1e-5,
        value_lr: float = 2.5e-4,
        value_epochs: int = 10,
        value_minibatch: int = 64,
        ppo_lr: float = 2.5e-4,
        ppo_clip: float = 0.2,
        ppo_epochs: int = 10,
        ppo_minibatch: int = 64,
        generator: torch.Generator | None = None,
    ) -> None:
        if algorithm not in ("trpo", "ppo"):
            raise ValueError(f"algorithm must be 'trpo' or 'ppo', got {algorithm!r}")
        self.algorithm = algorithm
        self.policy = make_policy(observation_space, action_space, policy_hidden)
        self.value_fn = ValueFunction(observation_space.shape[0], value_hidden)
        self.value_optimizer = torch.optim.Adam(self.value_fn.parameters(), lr=value_lr, fused=True)
        self.policy_optimizer = (
            torch.optim.Adam(self.policy.parameters(), lr=ppo_lr, fused=True)
            if algorithm == "ppo"
            else None
        )
        self.gamma, self.gae_lambda = gamma, gae_lambda
        self.max_kl, self.cg_iterations = max_kl, cg_iterations
        self.backtrack_ratio, self.max_backtracks = backtrack_ratio, max_backtracks
        self.damping = damping
        self.value_epochs, self.value_minibatch = value_epochs, value_minibatch
        self.ppo_clip, self.ppo_epochs, self.ppo_minibatch = ppo_clip, ppo_epochs, ppo_minibatch
        self.generator = generator

    def advantages(
        self, batch: Batch, intrinsic: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """GAE advantages and returns, both (T, N), of ``r_e + intrinsic``."""
        rewards = batch.reward if intrinsic is None else batch.reward + intrinsic
        t, n = rewards.shape
        with torch.no_grad():
            values = self.value_fn(batch.flat("obs")).reshape(t, n)
            next_values = self.value_fn(batch.flat("next_obs")).reshape(t, n)
        return gae(
            rewards, values, next_values, batch.terminated, batch.done, self.gamma, self.gae_lambda
        )

    def update(self, batch: Batch, intrinsic: torch.Tensor | None = None) -> dict[str, float]:
        """One policy update and one value-function fit on ``batch``.

        ``intrinsic`` is a (T, N) reward added to the extrinsic one for the
        advantages only (the returns reported elsewhere stay extrinsic).
        """
        advantages, returns = self.advantages(batch, intrinsic)
        obs, act = batch.flat("obs"), batch.flat("act")
        adv = centre(advantages.reshape(-1))
        stats: dict[str, float] = {}
        if self.algorithm == "trpo":
            step = trpo_step(
                self.policy,
                obs,
                act,
                adv,
                max_kl=self.max_kl,
                cg_iterations=self.cg_iterations,
                backtrack_ratio=self.backtrack_ratio,
                max_backtracks=self.max_backtracks,
                damping=self.damping,
            )
            stats.update(policy_kl=step.kl, backtracks=step.backtracks, accepted=step.accepted)
        else:
            stats["surrogate"] = ppo_step(
                self.policy,
                self.policy_optimizer,
                obs,
                act,
                adv,
                clip=self.ppo_clip,
                epochs=self.ppo_epochs,
                minibatch_size=self.ppo_minibatch,
                generator=self.generator,
            )
        stats["value_loss"] = fit_value_function(
            self.value_fn,
            self.value_optimizer,
            obs,
            returns.reshape(-1),
            epochs=self.value_epochs,
            minibatch_size=self.value_minibatch,
            generator=self.generator,
        )
        return stats


def train(
    env_id: str,
    algorithm: str = "trpo",
    epochs: int = 50,
    batch_size: int = 1000,
    num_envs: int = 2,
    seed: int = 0,
    env_kwargs: dict | None = None,
    progress: bool = False,
    **learner_kwargs,
) -> tuple[PolicyLearner, pd.DataFrame]:
    """Train one agent on the extrinsic reward of ``env_id`` alone.

    A plain TRPO (or PPO) run for any gymnasium task with a flat Box
    observation, e.g. the dense ``CartPole-v1`` of chapter 4; the paper's
    experiments go through :func:`surprise_lib.teaching.run` instead.

    Args:
        env_id: a registered gymnasium id.
        algorithm: "trpo" or "ppo".
        epochs: policy updates.
        batch_size: env steps per update, split over ``num_envs`` copies.
        seed: seeds torch and the environments.
        env_kwargs: keyword arguments for the environment.
        learner_kwargs: settings of :class:`PolicyLearner`.

    Returns the learner and a table with one row per epoch: ``epoch``,
    ``env_steps``, ``wall_time_s``, ``mean_return`` (episodes that ended in
    the epoch), ``episodes``.
    """
    if batch_size % num_envs:
        raise ValueError(f"batch_size ({batch_size}) must be a multiple of num_envs ({num_envs})")
    start = time.perf_counter()
    torch.manual_seed(seed)
    envs = make_vec_env(env_id, num_envs, **(env_kwargs or {}))
    learner = PolicyLearner(
        envs.single_observation_space,
        envs.single_action_space,
        algorithm=algorithm,
        generator=torch.Generator().manual_seed(seed),
        **learner_kwargs,
    )
    sampler = Sampler(envs, seed=seed)
    rows = []
    for epoch in tqdm(
        range(epochs), disable=not progress, desc=f"{env_id} {algorithm}", leave=False
    ):
        batch = sampler.collect(learner.policy, batch_size // num_envs)
        learner.update(batch)
        returns = batch.episode_returns
        rows.append(
            {
                "epoch": epoch,
                "env_steps": sampler.total_steps,
                "wall_time_s": time.perf_counter() - start,
                "mean_return": float(np.mean(returns)) if returns else float("nan"),
                "episodes": len(returns),
            }
        )
    envs.close()
    return learner, pd.DataFrame(rows)
