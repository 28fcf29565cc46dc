"""Sampling a batch of experience from N environment copies at once.

One policy forward pass per step serves all copies. The copies run with
gymnasium's ``SAME_STEP`` autoreset: a copy whose episode ends (goal, track
limit, torso limit, time limit) is reset within that step, and the true last
observation comes back in ``info["final_obs"]``, so every slot of a batch
holds a real transition. With 500-step episodes and 500 steps per copy per
batch this is garage's "whole episodes of batch_size steps" per epoch; an
episode cut by the end of a batch is bootstrapped from the value function in
GAE, continues in the next batch, and is reported when it ends.

The episode bookkeeping (return, length, whether any reward was earned) is
three numpy arrays updated in place: gymnasium's ``RecordEpisodeStatistics``
would add a dict per step and still not record "success".
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from torch import nn

from surprise_lib.policies import CategoricalPolicy, GaussianPolicy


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


class Sampler:
    """Collects batches from N environment copies, carrying episodes over.

    Episodes run on across calls: an episode still in progress when a batch
    ends continues in the next one (with the updated policy), and each batch
    reports only the episodes that ended inside it. With ``steps_per_env``
    equal to the episode length and no early terminations, every batch is
    exactly one whole episode per copy.

    Args:
        envs: a vector env with ``SAME_STEP`` autoreset (see :func:`make_vec_env`).
        action_seed: seeds the generator that draws the actions (an int or a
            ``numpy.random.SeedSequence``).
        reset_seed: seeds the copies' start states (copy i gets ``reset_seed + i``).
    """

    def __init__(
        self,
        envs: gym.vector.VectorEnv,
        action_seed: int | np.random.SeedSequence | None = None,
        reset_seed: int | None = None,
    ) -> None:
        mode = envs.metadata.get("autoreset_mode")
        if mode != AutoresetMode.SAME_STEP:
            raise ValueError(
                f"Sampler needs a vector env with SAME_STEP autoreset, got {mode!r}; "
                "build it with surprise_lib.rollout.make_vec_env"
            )
        self.envs = envs
        self.rng = np.random.default_rng(action_seed)
        n = envs.num_envs
        self._obs, _ = envs.reset(seed=reset_seed)
        self._return = np.zeros(n)
        self._length = np.zeros(n, dtype=np.int64)
        self._hit = np.zeros(n, dtype=bool)
        self.total_steps = 0

    def collect(self, policy: nn.Module, steps_per_env: int) -> Batch:
        """Run ``policy`` for ``steps_per_env`` steps in every copy.

        ``policy`` maps (N, obs_dim) float32 observations to a distribution.
        """
        envs, n = self.envs, self.envs.num_envs
        act_space = envs.single_action_space
        discrete = isinstance(act_space, spaces.Discrete)
        act_shape = () if discrete else act_space.shape
        act_dtype = np.int64 if discrete else np.float32
        # numpy buffers: writing a row costs a fraction of a torch index-assign.
        shape = (steps_per_env, n)
        obs_buf = np.empty((*shape, envs.single_observation_space.shape[0]), dtype=np.float32)
        next_buf = np.empty_like(obs_buf)
        act_buf = np.empty((*shape, *act_shape), dtype=act_dtype)
        env_act_buf = np.empty_like(act_buf)
        rew_buf = np.empty(shape, dtype=np.float32)
        term_buf = np.empty(shape, dtype=bool)
        done_buf = np.empty(shape, dtype=bool)
        episodes: tuple[list, list, list] = ([], [], [])

        draw = action_sampler(policy, self.rng)
        obs = self._obs
        for t in range(steps_per_env):
            obs_buf[t] = obs
            act_buf[t] = draw(obs_buf[t])
            env_act_buf[t] = env_action(act_buf[t], act_space)
            obs, reward, terminated, truncated, info = envs.step(env_act_buf[t])
            done = terminated | truncated
            next_buf[t] = obs
            rew_buf[t], term_buf[t], done_buf[t] = reward, terminated, done
            self._return += reward
            self._length += 1
            self._hit |= reward > 0
            if done.any():
                self._finish(done, info, next_buf[t], episodes)
        self._obs = obs
        self.total_steps += steps_per_env * n
        return Batch(
            *(torch.from_numpy(b) for b in (obs_buf, act_buf, env_act_buf, next_buf)),
            *(torch.from_numpy(b) for b in (rew_buf, term_buf, done_buf)),
            *episodes,
        )

    def _finish(self, done: np.ndarray, info: dict[str, Any], next_obs, episodes) -> None:
        """Record the episodes that just ended and put their true last observation
        (not the new start state) into ``next_obs``."""
        rows = np.flatnonzero(done)
        next_obs[rows] = np.stack(info["final_obs"][rows]).astype(np.float32)
        episodes[0].extend(self._return[rows].tolist())
        episodes[1].extend(self._length[rows].tolist())
        episodes[2].extend(self._hit[rows].tolist())
        self._return[rows], self._length[rows], self._hit[rows] = 0.0, 0, False

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue sampling exactly: the action generator,
        the episode bookkeeping, the current observations and the environments'
        own state (see :func:`surprise_lib.envs.vector_state`)."""
        from surprise_lib.envs import vector_state

        return {
            "rng": self.rng.bit_generator.state,
            "obs": torch.from_numpy(self._obs.copy()),
            "return": torch.from_numpy(self._return.copy()),
            "length": torch.from_numpy(self._length.copy()),
            "hit": torch.from_numpy(self._hit.copy()),
            "total_steps": self.total_steps,
            "envs": vector_state(self.envs),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        from surprise_lib.envs import load_vector_state

        self.rng.bit_generator.state = state["rng"]
        self._obs = state["obs"].numpy().copy()
        self._return = state["return"].numpy().copy()
        self._length = state["length"].numpy().copy()
        self._hit = state["hit"].numpy().copy()
        self.total_steps = int(state["total_steps"])
        load_vector_state(self.envs, state["envs"])
