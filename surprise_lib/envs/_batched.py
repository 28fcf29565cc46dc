"""A numpy ``VectorEnv`` that steps N copies of a task at once.

It behaves like gymnasium's ``SyncVectorEnv`` over N single environments made
with ``gym.make`` (which adds a ``TimeLimit``): sub-environment ``i`` draws its
start states from its own generator, seeded ``seed + i``. Both of gymnasium's
autoreset modes are offered, as ``SyncVectorEnv`` offers them:

- ``NEXT_STEP`` (the default): an episode that ends is reset on the *next*
  call to ``step``, which then returns the start observation with reward 0;
- ``SAME_STEP``: it is reset within the step that ended it; the returned
  observation is the new start state and ``info["final_obs"]`` (masked by
  ``info["_final_obs"]``) holds the last observation of the finished episode.
  Training uses this mode: every slot of a batch is then a real transition.

The tests check both against ``SyncVectorEnv`` step for step, resets included.

The only work per step is one call of a vectorised physics kernel (for the
classic tasks; the batched HalfCheetah loops over its MuJoCo copies); Python
loops run only over the (rare) sub-environments that reset.

A task whose single environment returns an ``info`` dict reports it through
two optional hooks; the base class lays the values out as ``SyncVectorEnv``
does, each key ``k`` with its mask ``_k``, and under ``SAME_STEP`` puts the
finished episodes' step info in ``info["final_info"]`` and their reset info
at the top level.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from surprise_lib.core.checks import integer


class BatchedClassicEnv(VectorEnv):
    """Base class: subclasses hold the physical state and implement three hooks.

    - ``_reset_rows(rows, rngs)``: draw start states for the given rows, one
      generator per row, exactly as the single environment's ``reset`` does.
    - ``_advance(actions, rows)``: step the given rows and return their
      ``(rewards, terminated)``.
    - ``_observe()``: the ``(N, obs_dim)`` observation of all rows.

    and optionally two more, which default to "no info":

    - ``_step_info()``: the info of the last ``_advance``, a dict of ``(N,)``
      arrays whose entries count at the rows it advanced;
    - ``_reset_info()``: the reset info, ``(N,)`` arrays whose entries count
      at the rows just reset.
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int,
        single_observation_space: spaces.Space,
        single_action_space: spaces.Space,
        max_episode_steps: int | None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
    ) -> None:
        self.num_envs = integer("num_envs", num_envs)
        modes = (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP)
        try:
            self.autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            self.autoreset_mode = None
        if self.autoreset_mode not in modes:
            raise ValueError(
                f"autoreset_mode must be one of {', '.join(m.value for m in modes)}; "
                f"got {autoreset_mode!r}"
            )
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        if max_episode_steps is not None:
            integer("max_episode_steps", max_episode_steps)
        self.max_episode_steps = max_episode_steps
        self.single_observation_space = single_observation_space
        self.single_action_space = single_action_space
        self.observation_space = batch_space(single_observation_space, num_envs)
        self.action_space = batch_space(single_action_space, num_envs)
        self.render_mode = None
        self._rngs: list[np.random.Generator | None] = [None] * num_envs
        self._elapsed = np.zeros(num_envs, dtype=np.int64)
        self._needs_reset = np.zeros(num_envs, dtype=bool)
        self._started = False

    #: names of the array attributes that hold the physical state (saved by get_state)
    _state_names: tuple[str, ...] = ()

    # -- hooks ---------------------------------------------------------------
    def _reset_rows(self, rows: np.ndarray, rngs: list[np.random.Generator]) -> None:
        raise NotImplementedError

    def _advance(self, actions: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _observe(self) -> np.ndarray:
        raise NotImplementedError

    def _check_actions(self, actions: Any) -> np.ndarray:
        raise NotImplementedError

    def _step_info(self) -> dict[str, np.ndarray]:
        return {}

    def _reset_info(self) -> dict[str, np.ndarray]:
        return {}

    def _vector_info(self, *parts: tuple[np.ndarray, dict[str, np.ndarray]]) -> dict[str, Any]:
        """Merge ``(rows mask, values)`` parts into gymnasium's vector info layout:
        a key appears only if some row has it, with zeros and a False mask elsewhere.
        The values must be fresh arrays: a part covering every row is used as is."""
        info: dict[str, Any] = {}
        parts = tuple((mask, values) for mask, values in parts if values and mask.any())
        if len(parts) == 1 and parts[0][0].all():  # every row, the usual step: no copies
            every = parts[0][0]
            for key, value in parts[0][1].items():
                info[key], info[f"_{key}"] = value, every.copy()
            return info
        for mask, values in parts:
            for key, value in values.items():
                if key not in info:
                    info[key] = np.zeros(self.num_envs, dtype=value.dtype)
                    info[f"_{key}"] = np.zeros(self.num_envs, dtype=bool)
                info[key][mask] = value[mask]
                info[f"_{key}"] |= mask
        return info

    # -- gymnasium API -------------------------------------------------------
    def reset(
        self,
        *,
        seed: int | list[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is None:
            seeds: list[int | None] = [None] * self.num_envs
        elif isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(
                    f"seed must be None, an int or a list of {self.num_envs} seeds, "
                    f"got a list of length {len(seeds)}"
                )
        mask = np.ones(self.num_envs, dtype=bool)
        if options is not None and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"])
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError(
                    f"options['reset_mask'] must be a bool array of shape ({self.num_envs},) "
                    f"with at least one True, got {mask!r}"
                )
        if not self._started and not mask.all():
            raise ValueError("the first reset must reset every sub-environment (no reset_mask)")
        rows = np.flatnonzero(mask)
        for i in rows:
            if seeds[i] is not None or self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random(seeds[i])
        self._reset_rows(rows, [self._rngs[i] for i in rows])
        self._elapsed[rows] = 0
        self._needs_reset[rows] = False
        self._started = True
        return self._observe(), self._vector_info((mask, self._reset_info()))

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        actions = self._check_actions(actions)
        rewards = np.zeros(self.num_envs, dtype=np.float64)
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = np.zeros(self.num_envs, dtype=bool)

        if self.autoreset_mode == AutoresetMode.SAME_STEP:
            return self._step_same(actions, rewards, truncated)
        resetting = self._needs_reset.copy()
        if resetting.any():
            stepping = np.flatnonzero(~resetting)
            rows = np.flatnonzero(resetting)
            self._reset_rows(rows, [self._rngs[i] for i in rows])
            self._elapsed[rows] = 0
        else:
            stepping = slice(None)
        if not isinstance(stepping, np.ndarray) or stepping.size:
            rewards[stepping], terminated[stepping] = self._advance(actions[stepping], stepping)
            self._elapsed[stepping] += 1
            if self.max_episode_steps is not None:
                truncated[stepping] = self._elapsed[stepping] >= self.max_episode_steps
        self._needs_reset = terminated | truncated
        info = self._vector_info((~resetting, self._step_info()), (resetting, self._reset_info()))
        return self._observe(), rewards, terminated, truncated, info

    def _step_same(self, actions, rewards, truncated):
        """``SAME_STEP`` autoreset: step every row, then reset the finished ones."""
        rewards[:], terminated = self._advance(actions, slice(None))
        self._elapsed += 1
        if self.max_episode_steps is not None:
            truncated[:] = self._elapsed >= self.max_episode_steps
        done = terminated | truncated
        obs = self._observe()
        step_info = self._step_info()
        info: dict[str, Any] = {}
        if done.any():
            rows = np.flatnonzero(done)
            info = {"final_obs": obs.copy(), "_final_obs": done}
            if step_info:
                info["final_info"] = self._vector_info((done, step_info))
                info["_final_info"] = done.copy()
            self._reset_rows(rows, [self._rngs[i] for i in rows])
            self._elapsed[rows] = 0
            obs = self._observe()
            info.update(self._vector_info((~done, step_info), (done, self._reset_info())))
        else:
            info.update(self._vector_info((~done, step_info)))
        return obs, rewards, terminated, truncated, info

    # -- saving --------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """The physical state, episode clocks and every copy's start-state
        generator: enough for :meth:`set_state` to continue bit for bit."""
        return {
            "arrays": {name: getattr(self, name).copy() for name in self._state_names},
            "elapsed": self._elapsed.copy(),
            "needs_reset": self._needs_reset.copy(),
            "started": self._started,
            "rngs": [None if rng is None else rng.bit_generator.state for rng in self._rngs],
        }

    def set_state(self, state: dict[str, Any]) -> None:
        for name in self._state_names:
            value = np.asarray(state["arrays"][name])
            if value.shape != getattr(self, name).shape:
                raise ValueError(
                    f"saved {name} has shape {value.shape}, this env {getattr(self, name).shape}"
                )
            setattr(self, name, value.copy())
        self._elapsed = np.asarray(state["elapsed"]).copy()
        self._needs_reset = np.asarray(state["needs_reset"]).copy()
        self._started = bool(state["started"])
        for i, rng_state in enumerate(state["rngs"]):
            if rng_state is None:
                self._rngs[i] = None
            else:
                self._rngs[i], _ = seeding.np_random(0)
                self._rngs[i].bit_generator.state = rng_state
