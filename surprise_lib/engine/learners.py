"""A reinforcement learner: a policy, a value function and their update.

:func:`update_learners` turns experience (with the extrinsic rewards, or a
shaped reward in their place) into advantages with GAE, updates the policy
with TRPO or PPO and then refits the value function on the GAE returns, for M
stacked learners at once (the engine's layout, :mod:`surprise_lib.learning.stacked`).
The Teacher of the paper is one of these; so are the TRPO and PPO baselines.
:class:`LearnerSettings` holds all of it. :func:`train` trains one learner
alone on any gymnasium task, through the same update.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pandas as pd
import torch
from tqdm.auto import tqdm

from surprise_lib.core import checks, seeding
from surprise_lib.core.settings import Settings, setting
from surprise_lib.engine.rollout import Batch
from surprise_lib.engine.sampler import StackedSampler
from surprise_lib.learning.policies import ValueFunction, make_policy
from surprise_lib.learning.ppo import PPOSettings, ppo_steps
from surprise_lib.learning.stacked import MemberAdam, StackedPolicy, StackedValue
from surprise_lib.learning.trpo import TRPOSettings, trpo_steps
from surprise_lib.learning.values import ValueSettings, centre, fit_values, gae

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


def stack_field(batches: list[Batch], name: str) -> torch.Tensor:
    """One field of M batches as (M, T*N, ...)."""
    return torch.stack([b.flat(name) for b in batches])


def update_learners(
    policy: StackedPolicy,
    value_fn: StackedValue,
    value_optimizer: torch.optim.Optimizer,
    policy_optimizer: torch.optim.Optimizer | None,
    batches: list[Batch],
    rewards: torch.Tensor | None,
    settings: LearnerSettings,
    generators: Sequence[torch.Generator],
) -> list[dict[str, float]]:
    """GAE, one TRPO step (PPO's update when ``policy_optimizer`` is given) and
    the value fit for each of M learners, on its ``batches[m]`` with ``rewards``
    (M, T*N) in place of the extrinsic rewards (None: the extrinsic ones);
    ``generators[m]`` draws member m's minibatches. Returns each member's
    ``policy_kl``, ``trpo_backtracks``, ``trpo_accepted`` (NaN for PPO) and
    ``value_loss``."""
    obs, act = stack_field(batches, "obs"), stack_field(batches, "act")
    t, n = batches[0].reward.shape
    m_count = len(batches)
    rewards = stack_field(batches, "reward") if rewards is None else rewards
    with torch.no_grad():
        values = value_fn(obs)
        next_values = value_fn(stack_field(batches, "next_obs"))

    def time_major(x: torch.Tensor) -> torch.Tensor:
        return x.reshape(m_count, t, n).transpose(0, 1).reshape(t, m_count * n)

    terminated = torch.cat([b.terminated for b in batches], dim=1)
    done = torch.cat([b.done for b in batches], dim=1)
    s = settings
    advantages, returns = gae(
        time_major(rewards), time_major(values), time_major(next_values),
        terminated, done, gamma=s.gamma, gae_lambda=s.gae_lambda,
    )  # fmt: skip

    def member_major(x: torch.Tensor) -> torch.Tensor:
        return x.reshape(t, m_count, n).transpose(0, 1).reshape(m_count, t * n)

    adv = member_major(advantages)
    if s.center_advantages:
        adv = centre(adv)
    nan = float("nan")
    if policy_optimizer is not None:
        ppo_steps(policy, policy_optimizer, obs, act, adv, s.ppo, generators)
        stats = [{"policy_kl": nan, "trpo_backtracks": nan, "trpo_accepted": nan}] * m_count
    else:
        step = trpo_steps(policy, obs, act, adv, s.trpo)
        stats = [
            {
                "policy_kl": step.kl[m].item(),
                "trpo_backtracks": float(step.backtracks[m]),
                "trpo_accepted": float(step.accepted[m]),
            }
            for m in range(m_count)
        ]
    value_loss = fit_values(
        value_fn, value_optimizer, obs, member_major(returns), s.value, generators
    )
    return [dict(row, value_loss=value_loss[m].item()) for m, row in enumerate(stats)]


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
) -> tuple[torch.nn.Module, pd.DataFrame]:
    """Train one agent on the extrinsic reward of ``env_id`` alone.

    A plain TRPO (or PPO) run for any gymnasium task with a flat Box
    observation, e.g. the dense ``CartPole-v1`` of chapter 4, on the engine's
    updates (:func:`update_learners` with one member); the paper's
    experiments go through :func:`surprise_lib.engine.teaching.run` instead.

    ``epochs`` updates of ``batch_size`` env steps each, split over
    ``num_envs`` copies; ``seed`` roots every random stream
    (:mod:`surprise_lib.core.seeding`); ``env_kwargs`` go to the environment.

    Returns the trained policy and a table with one row per epoch: ``epoch``,
    ``env_steps``, ``wall_time_s``, ``mean_return`` (episodes that ended in
    the epoch), ``episodes``.
    """
    checks.one_of("algorithm", algorithm, ALGORITHMS)
    if batch_size % num_envs:
        raise ValueError(f"batch_size ({batch_size}) must be a multiple of num_envs ({num_envs})")
    s = settings if settings is not None else LearnerSettings()
    start = time.perf_counter()
    streams = seeding.streams(seed)
    sampler = StackedSampler(
        env_id, num_envs, env_kwargs or {},
        [streams["teacher_actions"]], [seeding.int_seed(streams["teacher_resets"])],
    )  # fmt: skip
    obs_space, act_space = sampler.single_observation_space, sampler.single_action_space
    with seeding.torch_seeded(streams["teacher_init"]):
        single = make_policy(obs_space, act_space, s.policy_hidden)
        value = ValueFunction(obs_space.shape[0], s.value.hidden_sizes)
    policy, value_fn = StackedPolicy([single]), StackedValue([value])
    value_optimizer = MemberAdam(value_fn.parameters(), lr=s.value.lr)
    policy_optimizer = MemberAdam(policy.parameters(), lr=s.ppo.lr) if algorithm == "ppo" else None
    generators = [seeding.torch_generator(streams["learner_batches"])]
    rows = []
    for epoch in tqdm(
        range(epochs), disable=not progress, desc=f"{env_id} {algorithm}", leave=False
    ):
        batches = sampler.collect(policy, batch_size // num_envs)
        update_learners(
            policy, value_fn, value_optimizer, policy_optimizer, batches, None, s, generators
        )
        returns = batches[0].episode_returns
        mean = float(np.mean(returns)) if returns else float("nan")
        wall = time.perf_counter() - start
        rows.append(dict(epoch=epoch, env_steps=sampler.total_steps, wall_time_s=wall,
                         mean_return=mean, episodes=len(returns)))  # fmt: skip
    sampler.envs.close()
    policy.write_member(0, single)
    return single, pd.DataFrame(rows)
