"""Sampling a batch of experience from N environment copies at once.

One policy forward pass per step serves all copies. A copy whose episode ends
(goal, track limit, torso limit, time limit) is reset on the spot, so every
slot of a batch holds a real transition. With 500-step episodes and 500 steps
per copy per batch this is garage's "whole episodes of batch_size steps" per
epoch; an episode cut by the end of a batch is bootstrapped from the value
function in GAE, continues in the next batch, and is reported when it ends.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from surprise_lib.policies import env_action


def make_vec_env(env_id: str, num_envs: int, **kwargs) -> gym.vector.VectorEnv:
    """N copies of ``env_id``: this library's batched numpy environment where
    it has one, else gymnasium's SyncVectorEnv.

    Other packages' ``vector_entry_point`` environments are not used: the
    sampler resets finished copies with ``reset_mask``, which they need not
    support (gymnasium's own batched CartPole ignores it).
    """
    spec = gym.spec(env_id)
    ours = spec.namespace == "surprise_lib" and spec.vector_entry_point is not None
    mode = "vector_entry_point" if ours else "sync"
    return gym.make_vec(env_id, num_envs=num_envs, vectorization_mode=mode, **kwargs)


def minibatches(
    *tensors: torch.Tensor, size: int, generator: torch.Generator | None = None
) -> Iterator[tuple[torch.Tensor, ...]]:
    """One shuffled pass over equally long tensors, ``size`` rows at a time
    (the last minibatch may be smaller); the same permutation for all."""
    order = torch.randperm(tensors[0].shape[0], generator=generator)
    yield from zip(*(t[order].split(size) for t in tensors), strict=True)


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


class Sampler:
    """Collects batches from N environment copies, carrying episodes over.

    Episodes run on across calls: an episode still in progress when a batch
    ends continues in the next one (with the updated policy), and each batch
    reports only the episodes that ended inside it. With ``steps_per_env``
    equal to the episode length and no early terminations, every batch is
    exactly one whole episode per copy.

    Args:
        envs: a vector env with NEXT_STEP autoreset (ours or SyncVectorEnv).
        seed: seeds the copies' start states (copy i gets seed + i).
    """

    def __init__(self, envs: gym.vector.VectorEnv, seed: int | None = None) -> None:
        self.envs = envs
        # Draws the actions of policies with a numpy fast path (see policies).
        self.rng = np.random.default_rng(seed)
        n = envs.num_envs
        self._obs, _ = envs.reset(seed=seed)
        self._return = np.zeros(n)
        self._length = np.zeros(n, dtype=np.int64)
        self._hit = np.zeros(n, dtype=bool)
        self.total_steps = 0

    def collect(self, policy: torch.nn.Module, steps_per_env: int) -> Batch:
        """Run ``policy`` for ``steps_per_env`` steps in every copy.

        ``policy`` maps (N, obs_dim) float32 observations to a distribution.
        """
        envs = self.envs
        n = envs.num_envs
        act_space = envs.single_action_space
        obs_dim = envs.single_observation_space.shape[0]
        discrete = isinstance(act_space, spaces.Discrete)
        act_shape = () if discrete else act_space.shape
        act_dtype = np.int64 if discrete else np.float32

        # numpy buffers: writing a row costs a fraction of a torch index-assign.
        obs_buf = np.empty((steps_per_env, n, obs_dim), dtype=np.float32)
        next_buf = np.empty((steps_per_env, n, obs_dim), dtype=np.float32)
        act_buf = np.empty((steps_per_env, n, *act_shape), dtype=act_dtype)
        env_act_buf = np.empty((steps_per_env, n, *act_shape), dtype=act_dtype)
        rew_buf = np.empty((steps_per_env, n), dtype=np.float32)
        term_buf = np.empty((steps_per_env, n), dtype=bool)
        done_buf = np.empty((steps_per_env, n), dtype=bool)
        returns, lengths, success = [], [], []

        # This library's policies sample in numpy (the weights are fixed for the
        # whole batch); any other module returning a distribution works too.
        if hasattr(policy, "numpy_sampler"):
            draw = policy.numpy_sampler(self.rng)
        else:

            def draw(o: np.ndarray) -> np.ndarray:
                with torch.no_grad():
                    return policy(torch.from_numpy(o)).sample().numpy()

        obs = self._obs
        for t in range(steps_per_env):
            obs_buf[t] = obs
            act = draw(obs_buf[t])
            applied = env_action(act, act_space)
            next_obs, reward, terminated, truncated, _ = envs.step(applied)
            done = terminated | truncated

            act_buf[t] = act
            env_act_buf[t] = applied
            next_buf[t] = next_obs
            rew_buf[t] = reward
            term_buf[t] = terminated
            done_buf[t] = done

            self._return += reward
            self._length += 1
            self._hit |= reward > 0
            if done.any():
                for i in np.flatnonzero(done):
                    returns.append(float(self._return[i]))
                    lengths.append(int(self._length[i]))
                    success.append(bool(self._hit[i]))
                self._return[done], self._length[done], self._hit[done] = 0.0, 0, False
                # Reset the finished copies now, so every slot is a real transition.
                reset_obs, _ = envs.reset(options={"reset_mask": done})
                next_obs = np.where(done[:, None], reset_obs, next_obs)
            obs = next_obs
        batch = Batch(
            obs=torch.from_numpy(obs_buf),
            act=torch.from_numpy(act_buf),
            env_act=torch.from_numpy(env_act_buf),
            next_obs=torch.from_numpy(next_buf),
            reward=torch.from_numpy(rew_buf),
            terminated=torch.from_numpy(term_buf),
            done=torch.from_numpy(done_buf),
            episode_returns=returns,
            episode_lengths=lengths,
            episode_success=success,
        )
        self._obs = obs
        self.total_steps += steps_per_env * n
        return batch
