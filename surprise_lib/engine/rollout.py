"""The parts of sampling experience: environments, actions and the batch.

- :func:`make_vec_env`, N copies of a task as one vector environment with
  gymnasium's ``SAME_STEP`` autoreset (the library's batched classic-control
  and HalfCheetah environments for its own ids);
- :func:`env_action`, a sampled action as the environment applies it;
- :func:`numpy_mlp` and :func:`action_sampler`, one policy's actions drawn in
  numpy (the replays and the renderer use them);
- :class:`Batch`, time-major experience.

:class:`~surprise_lib.engine.sampler.StackedSampler` collects the batches,
for one policy or for M stacked ones.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from torch import nn

from surprise_lib.learning.policies import CategoricalPolicy, GaussianPolicy


def make_vec_env(
    env_id: str, num_envs: int, *, batched: bool = True, **kwargs
) -> gym.vector.VectorEnv:
    """N copies of ``env_id`` with ``SAME_STEP`` autoreset: this library's
    batched environment where it has one, else gymnasium's SyncVectorEnv.

    ``batched=False`` takes gymnasium's SyncVectorEnv of the single
    environment even where a batched one exists: the two agree step for step,
    and the tests compare them."""
    if not isinstance(batched, bool):
        raise ValueError(f"batched must be True or False, got {batched!r}")
    spec = gym.spec(env_id)
    if batched and spec.namespace == "surprise_lib" and spec.vector_entry_point is not None:
        return gym.make_vec(
            env_id,
            num_envs=num_envs,
            vectorization_mode="vector_entry_point",
            autoreset_mode=AutoresetMode.SAME_STEP,
            **kwargs,
        )
    return gym.make_vec(
        env_id,
        num_envs=num_envs,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP},
        **kwargs,
    )


def env_action(action: np.ndarray, action_space: spaces.Space) -> np.ndarray:
    """What the environment actually applies: Box actions clipped to bounds."""
    if isinstance(action_space, spaces.Box):
        return np.clip(action, action_space.low, action_space.high)
    return action


def numpy_mlp(net: nn.Sequential) -> Callable[[np.ndarray], np.ndarray]:
    """A numpy copy of a Linear/Tanh MLP's forward pass (weights frozen now).

    Collecting a batch calls the policy once per step on a handful of rows,
    where torch's per-call overhead is several times the arithmetic; a numpy
    forward pass of the same weights costs a fraction of it. The result equals
    the torch forward pass up to float32 rounding.
    """
    layers = []
    for module in net:
        if isinstance(module, nn.Linear):
            weight = module.weight.detach().numpy().T.copy()
            layers.append((weight, module.bias.detach().numpy().copy(), False))
        elif isinstance(module, nn.Tanh):
            weight, bias, _ = layers[-1]
            layers[-1] = (weight, bias, True)
        else:
            raise TypeError(f"numpy_mlp supports Linear and Tanh layers, got {module}")

    def forward(x: np.ndarray) -> np.ndarray:
        for weight, bias, tanh in layers:
            x = x @ weight + bias
            if tanh:
                np.tanh(x, out=x)
        return x

    return forward


def action_sampler(
    policy: nn.Module, rng: np.random.Generator
) -> Callable[[np.ndarray], np.ndarray]:
    """``obs (N, obs_dim) float32 -> actions`` drawn with ``rng`` from ``policy``'s
    current weights: in numpy for this library's policies, through torch for
    any other module that returns a distribution (which then draws from
    torch's global generator)."""
    if isinstance(policy, GaussianPolicy):
        mean = numpy_mlp(policy.mean_net)
        std = policy.log_std.detach().exp().numpy().copy()

        def gaussian(obs: np.ndarray) -> np.ndarray:
            mu = mean(obs)
            return (mu + std * rng.standard_normal(mu.shape, dtype=np.float32)).astype(np.float32)

        return gaussian
    if isinstance(policy, CategoricalPolicy):
        logits_fn = numpy_mlp(policy.logits_net)

        def categorical(obs: np.ndarray) -> np.ndarray:
            # Inverse-CDF draw from the softmax of the logits.
            logits = logits_fn(obs)
            probs = np.exp(logits - logits.max(axis=1, keepdims=True))
            cdf = np.cumsum(probs, axis=1)
            u = rng.random((len(obs), 1)) * cdf[:, -1:]
            return np.minimum((u > cdf).sum(axis=1), logits.shape[1] - 1).astype(np.int64)

        return categorical

    def through_torch(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return policy(torch.from_numpy(obs)).sample().numpy()

    return through_torch


@dataclass
class Batch:
    """Time-major experience: every tensor has leading shape (T, N).

    ``act`` is what the policy sampled (used for log-likelihoods), ``env_act``
    what the environment applied (clipped to the action bounds; used by the
    dynamics models). ``next_obs`` is the true next observation, also on the
    last step of an episode. ``done`` marks the end of an episode after a step.
    """

    obs: torch.Tensor
    act: torch.Tensor
    env_act: torch.Tensor
    next_obs: torch.Tensor
    reward: torch.Tensor
    terminated: torch.Tensor
    done: torch.Tensor
    episode_returns: list[float] = field(default_factory=list)
    episode_lengths: list[int] = field(default_factory=list)
    episode_success: list[bool] = field(default_factory=list)

    @property
    def num_steps(self) -> int:
        return self.reward.numel()

    def flat(self, name: str) -> torch.Tensor:
        """One field with (T, N) merged into T*N rows."""
        value = getattr(self, name)
        return value.reshape(-1, *value.shape[2:])
