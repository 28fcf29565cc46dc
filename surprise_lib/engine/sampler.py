"""Collecting batches of experience: :class:`StackedSampler`.

M members' policies act in one vector environment of M x N copies (member m
owns copies m*N ... m*N + N - 1, its copy i started from its reset seed plus
i), with one numpy forward pass of the M stacked policies per step and each
member's actions drawn from its own generator. A lone policy is a stack of
one. numpy's stacked matrix product multiplies each member's slice as the
single product does, and the physics is elementwise, so member m's batch
does not depend on the other members, bit for bit.

The copies run with gymnasium's ``SAME_STEP`` autoreset: a copy whose
episode ends (goal, track limit, torso limit, time limit) is reset within
that step, and the true last observation comes back in
``info["final_obs"]``, so every slot of a batch holds a real transition.
Episodes run on across calls: with 500-step episodes and 500 steps per copy
per batch this is garage's "whole episodes of batch_size steps" per epoch;
an episode cut by the end of a batch is bootstrapped from the value function
in GAE, continues in the next batch (with the updated policy), and is
reported in the batch in which it ends. The episode bookkeeping (return,
length, whether any reward was earned) is three numpy arrays updated in
place: gymnasium's ``RecordEpisodeStatistics`` would add a dict per step and
still not record "success".
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from surprise_lib.engine.rollout import Batch, env_action, make_vec_env
from surprise_lib.learning.stacked import StackedMLP, StackedPolicy, tanh


def numpy_stacked_mlp(
    net: StackedMLP, members: int | None = None
) -> Callable[[np.ndarray], np.ndarray]:
    """A numpy copy of a tanh :class:`~surprise_lib.learning.stacked.StackedMLP`'s forward
    pass for its first ``members`` members (all by default), (M, n, in) ->
    (M, n, out), with the weights as they are now."""
    if net.activation is not tanh or net.activate_last:
        raise ValueError("numpy_stacked_mlp takes the policies' tanh MLPs")
    k = slice(members)
    layers = [
        (w[k].detach().numpy().transpose(0, 2, 1).copy(), b[k].detach().numpy()[:, None, :].copy())
        for w, b in zip(net.weights, net.biases, strict=True)
    ]
    last = len(layers) - 1

    def forward(x: np.ndarray) -> np.ndarray:
        for i, (weight, bias) in enumerate(layers):
            x = np.matmul(x, weight) + bias
            if i < last:
                np.tanh(x, out=x)
        return x

    return forward


def stacked_action_sampler(
    policy: StackedPolicy, rngs: Sequence[np.random.Generator], steps: int, n: int
) -> Callable[[np.ndarray], np.ndarray]:
    """``obs (M, n, obs_dim) -> actions (M, n, ...)`` for each of the next
    ``steps`` steps, member m's drawn with ``rngs[m]`` exactly as
    :func:`surprise_lib.engine.rollout.action_sampler` draws one policy's; M is
    ``len(rngs)``, the policy's first members (a batch's ballast comes last).

    The random numbers of all ``steps`` steps are drawn up front, one call per
    member: numpy's generators fill an array in order, so member m's numbers
    are those that ``steps`` draws of one step each would give, and its
    generator ends in the same state. Drawing them step by step cost a call
    per member and step: for 16 members 28 microseconds a step (categorical)
    and 32 (Gaussian), measured on their own."""
    forward = numpy_stacked_mlp(policy.net, len(rngs))
    if policy.discrete:
        uniforms = iter(np.stack([rng.random((steps, n, 1)) for rng in rngs], axis=1))

        def categorical(obs: np.ndarray) -> np.ndarray:
            logits = forward(obs)
            probs = np.exp(logits - logits.max(axis=2, keepdims=True))
            cdf = np.cumsum(probs, axis=2)
            u = next(uniforms) * cdf[..., -1:]
            return np.minimum((u > cdf).sum(axis=2), logits.shape[2] - 1).astype(np.int64)

        return categorical
    std = policy.log_std[: len(rngs)].detach().exp().numpy()[:, None, :].copy()
    act_dim = std.shape[2]
    normals = iter(
        np.stack(
            [rng.standard_normal((steps, n, act_dim), dtype=np.float32) for rng in rngs], axis=1
        )
    )

    def gaussian(obs: np.ndarray) -> np.ndarray:
        mu = forward(obs)
        return (mu + std * next(normals)).astype(np.float32)

    return gaussian


class StackedSampler:
    """M members' samplers over one environment of M x N copies.

    Args:
        env_id, num_envs, env_kwargs: each member's N copies of the task.
        action_seeds: one per member, seeding its action generator.
        reset_seeds: one per member; its copy i starts from ``reset_seed + i``.
    """

    def __init__(
        self,
        env_id: str,
        num_envs: int,
        env_kwargs: dict[str, Any],
        action_seeds: Sequence[Any],
        reset_seeds: Sequence[int],
    ) -> None:
        self.members, self.n = len(action_seeds), num_envs
        self.envs = make_vec_env(env_id, self.members * num_envs, **env_kwargs)
        self.rngs = [np.random.default_rng(s) for s in action_seeds]
        seeds = [int(s) + i for s in reset_seeds for i in range(num_envs)]
        self._obs, _ = self.envs.reset(seed=seeds)
        total = self.members * num_envs
        self._return = np.zeros(total)
        self._length = np.zeros(total, dtype=np.int64)
        self._hit = np.zeros(total, dtype=bool)
        self.total_steps = 0

    @property
    def single_observation_space(self) -> spaces.Space:
        return self.envs.single_observation_space

    @property
    def single_action_space(self) -> spaces.Space:
        return self.envs.single_action_space

    def collect(self, policy: StackedPolicy | nn.Module, steps_per_env: int) -> list[Batch]:
        """Run every member's policy for ``steps_per_env`` steps in each of its
        copies; one :class:`~surprise_lib.engine.rollout.Batch` per member. ``policy``
        is a :class:`~surprise_lib.learning.stacked.StackedPolicy`, or for a sampler of
        one member a single policy of :mod:`surprise_lib.learning.policies`. It may
        stack more members than the sampler has (a batch's ballast, last):
        they take no steps."""
        if not isinstance(policy, StackedPolicy):
            policy = StackedPolicy([policy])
        m, n, envs = self.members, self.n, self.envs
        act_space = envs.single_action_space
        discrete = isinstance(act_space, spaces.Discrete)
        act_shape = () if discrete else act_space.shape
        act_dtype = np.int64 if discrete else np.float32
        shape = (steps_per_env, m * n)
        obs_buf = np.empty((*shape, envs.single_observation_space.shape[0]), dtype=np.float32)
        next_buf = np.empty_like(obs_buf)
        act_buf = np.empty((*shape, *act_shape), dtype=act_dtype)
        env_act_buf = np.empty_like(act_buf)
        rew_buf = np.empty(shape, dtype=np.float32)
        term_buf = np.empty(shape, dtype=bool)
        done_buf = np.empty(shape, dtype=bool)
        episodes = [([], [], []) for _ in range(m)]
        draw = stacked_action_sampler(policy, self.rngs, steps_per_env, n)
        obs = self._obs
        for t in range(steps_per_env):
            obs_buf[t] = obs
            act = draw(obs_buf[t].reshape(m, n, -1))
            act_buf[t] = act.reshape(m * n, *act_shape)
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
        bufs = (obs_buf, act_buf, env_act_buf, next_buf, rew_buf, term_buf, done_buf)
        return [
            Batch(
                *(torch.from_numpy(np.ascontiguousarray(b[:, k * n : (k + 1) * n])) for b in bufs),
                *(list(e) for e in episodes[k]),
            )
            for k in range(m)
        ]

    def _finish(self, done: np.ndarray, info: dict[str, Any], next_obs, episodes) -> None:
        """Record the episodes that just ended, member by member, and put their
        true last observation into ``next_obs``."""
        rows = np.flatnonzero(done)
        next_obs[rows] = np.stack(info["final_obs"][rows]).astype(np.float32)
        for row in rows:
            returns, lengths, hits = episodes[row // self.n]
            returns.append(float(self._return[row]))
            lengths.append(int(self._length[row]))
            hits.append(bool(self._hit[row]))
        self._return[rows], self._length[rows], self._hit[rows] = 0.0, 0, False

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        from surprise_lib.envs import vector_state

        return {
            "rngs": [rng.bit_generator.state for rng in self.rngs],
            "obs": torch.from_numpy(self._obs.copy()),
            "return": torch.from_numpy(self._return.copy()),
            "length": torch.from_numpy(self._length.copy()),
            "hit": torch.from_numpy(self._hit.copy()),
            "total_steps": self.total_steps,
            "envs": vector_state(self.envs),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        from surprise_lib.envs import load_vector_state

        for rng, saved in zip(self.rngs, state["rngs"], strict=True):
            rng.bit_generator.state = saved
        self._obs = state["obs"].numpy().copy()
        self._return = state["return"].numpy().copy()
        self._length = state["length"].numpy().copy()
        self._hit = state["hit"].numpy().copy()
        self.total_steps = int(state["total_steps"])
        load_vector_state(self.envs, state["envs"])
