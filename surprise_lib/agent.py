"""A reinforcement learner: a policy, a value function and their update.

:class:`PolicyLearner` turns a :class:`~surprise_lib.rollout.Batch` (with
the extrinsic rewards, or a shaped reward in their place) into advantages
with GAE, updates the policy with TRPO or PPO and then refits the value
function on the GAE returns. The Teacher of the paper is one of these; so
are the TRPO and PPO baselines. :class:`LearnerSettings` holds all of it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import pandas as pd
import torch
from gymnasium import spaces
from tqdm.auto import tqdm

from surprise_lib import checks, seeding
from surprise_lib.learning import ValueSettings, centre, fit_value_function, gae
from surprise_lib.policies import ValueFunction, make_policy
from surprise_lib.ppo import PPOSettings, ppo_step
from surprise_lib.rollout import Batch, Sampler, make_vec_env
from surprise_lib.settings import Settings, setting
from surprise_lib.trpo import TRPOSettings, trpo_step

ALGORITHMS = ("trpo", "ppo")


@dataclass(frozen=True)
class LearnerSettings(Settings):
    """A policy-gradient learner: its policy network, advantages, update and value fit."""

    policy_hidden: tuple[int, ...] = setting((128, 128), checks.widths)
    """hidden tanh layers of the policy MLP; the Teacher's (128, 128)"""
    gamma: float = setting(0.99, checks.unit_interval)
    """discount factor; 0.99"""
    gae_lambda: float = setting(0.98, checks.unit_interval)
    """GAE lambda; 0.98 (typical 0.9-1)"""
    center_advantages: bool = True
    """standardise the advantages (mean 0, sd 1) before each update: garage's center_adv"""
    trpo: TRPOSettings = setting(TRPOSettings)
    """the TRPO step (used when the algorithm is trpo)"""
    ppo: PPOSettings = setting(PPOSettings)
    """the PPO update (used when the algorithm is ppo)"""
    value: ValueSettings = setting(ValueSettings)
    """the value function and its fit"""


class PolicyLearner:
    """Policy + value function updated by ``algorithm`` ("trpo" or "ppo").

    Args:
        observation_space, action_space: the task's (flat Box; Box or Discrete).
        settings: a :class:`LearnerSettings` (default: the paper's Teacher).
        algorithm: "trpo" or "ppo".
        generator: draws the minibatch order of the value fit and of PPO.

    The networks are initialised from torch's global generator (wrap the
    construction in :func:`surprise_lib.seeding.torch_seeded` to seed it).
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        settings: LearnerSettings | None = None,
        algorithm: Literal["trpo", "ppo"] = "trpo",
        generator: torch.Generator | None = None,
    ) -> None:
        self.settings = s = settings if settings is not None else LearnerSettings()
        self.algorithm = checks.one_of("algorithm", algorithm, ALGORITHMS)
        self.policy = make_policy(observation_space, action_space, s.policy_hidden)
        self.value_fn = ValueFunction(observation_space.shape[0], s.value.hidden_sizes)
        self.value_optimizer = torch.optim.Adam(
            self.value_fn.parameters(), lr=s.value.lr, fused=True
        )
        self.policy_optimizer = (
            torch.optim.Adam(self.policy.parameters(), lr=s.ppo.lr, fused=True)
            if algorithm == "ppo"
            else None
        )
        self.generator = generator if generator is not None else torch.Generator()

    def advantages(
        self, batch: Batch, rewards: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """GAE advantages and returns, both (T, N), of ``rewards`` (default: the
        batch's extrinsic rewards)."""
        rewards = batch.reward if rewards is None else rewards
        t, n = rewards.shape
        with torch.no_grad():
            values = self.value_fn(batch.flat("obs")).reshape(t, n)
            next_values = self.value_fn(batch.flat("next_obs")).reshape(t, n)
        s = self.settings
        return gae(
            rewards,
            values,
            next_values,
            batch.terminated,
            batch.done,
            gamma=s.gamma,
            gae_lambda=s.gae_lambda,
        )

    def update(self, batch: Batch, rewards: torch.Tensor | None = None) -> dict[str, float]:
        """One policy update and one value-function fit on ``batch``.

        ``rewards`` (T, N) replaces the batch's extrinsic rewards for the
        advantages (the Teacher's shaped reward); the returns reported
        elsewhere stay extrinsic. Returns ``value_loss`` and, for TRPO,
        ``policy_kl``, ``backtracks`` and ``accepted`` (1.0 or 0.0), for PPO
        ``surrogate``.
        """
        advantages, returns = self.advantages(batch, rewards)
        obs, act = batch.flat("obs"), batch.flat("act")
        adv = advantages.reshape(-1)
        if self.settings.center_advantages:
            adv = centre(adv)
        stats: dict[str, float] = {}
        if self.algorithm == "trpo":
            step = trpo_step(self.policy, obs, act, adv, self.settings.trpo)
            stats.update(
                policy_kl=step.kl, backtracks=float(step.backtracks), accepted=float(step.accepted)
            )
        else:
            stats["surrogate"] = ppo_step(
                self.policy, self.policy_optimizer, obs, act, adv, self.settings.ppo, self.generator
            )
        stats["value_loss"] = fit_value_function(
            self.value_fn,
            self.value_optimizer,
            obs,
            returns.reshape(-1),
            self.settings.value,
            self.generator,
        )
        return stats

    def state_dict(self) -> dict[str, Any]:
        """Networks, optimisers and the minibatch generator (for checkpoints)."""
        return {
            "policy": self.policy.state_dict(),
            "value_fn": self.value_fn.state_dict(),
            "value_optimizer": self.value_optimizer.state_dict(),
            "policy_optimizer": None
            if self.policy_optimizer is None
            else self.policy_optimizer.state_dict(),
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.policy.load_state_dict(state["policy"])
        self.value_fn.load_state_dict(state["value_fn"])
        self.value_optimizer.load_state_dict(state["value_optimizer"])
        if self.policy_optimizer is not None:
            self.policy_optimizer.load_state_dict(state["policy_optimizer"])
        self.generator.set_state(state["generator"])


def train(
    env_id: str,
    algorithm: Literal["trpo", "ppo"] = "trpo",
    epochs: int = 50,
    batch_size: int = 1000,
    num_envs: int = 2,
    seed: int = 0,
    env_kwargs: dict | None = None,
    settings: LearnerSettings | None = None,
    progress: bool = False,
) -> tuple[PolicyLearner, pd.DataFrame]:
    """Train one agent on the extrinsic reward of ``env_id`` alone.

    A plain TRPO (or PPO) run for any gymnasium task with a flat Box
    observation, e.g. the dense ``CartPole-v1`` of chapter 4; the paper's
    experiments go through :func:`surprise_lib.teaching.run` instead.

    ``epochs`` updates of ``batch_size`` env steps each, split over
    ``num_envs`` copies; ``seed`` roots every random stream
    (:mod:`surprise_lib.seeding`); ``env_kwargs`` go to the environment.

    Returns the learner and a table with one row per epoch: ``epoch``,
    ``env_steps``, ``wall_time_s``, ``mean_return`` (episodes that ended in
    the epoch), ``episodes``.
    """
    if batch_size % num_envs:
        raise ValueError(f"batch_size ({batch_size}) must be a multiple of num_envs ({num_envs})")
    start = time.perf_counter()
    streams = seeding.streams(seed)
    envs = make_vec_env(env_id, num_envs, **(env_kwargs or {}))
    with seeding.torch_seeded(streams["teacher_init"]):
        learner = PolicyLearner(
            envs.single_observation_space,
            envs.single_action_space,
            settings,
            algorithm,
            generator=seeding.torch_generator(streams["learner_batches"]),
        )
    sampler = Sampler(envs, streams["teacher_actions"], seeding.int_seed(streams["teacher_resets"]))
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
