"""Sparse MountainCar: gymnasium's continuous mountain car with only the goal reward.

The car starts in the valley (position ~ U(-0.6, -0.4), velocity 0) and must
reach position 0.45. Its engine is too weak to drive straight up, so it has to
rock back and forth. The reward is 100 on the step that reaches the goal (the
episode then ends) and 0 everywhere else: there is no action cost, so a random
policy gets no signal at all until it happens to reach the flag.

The ``power`` knob scales the engine: velocity grows by ``force * power`` per
step. In the authors' code the Teacher has gymnasium's 0.0015 and the Student
2/3 of it, 0.001, which we follow (see the Fidelity notes for the paper's
misprinted values).

Physics. The step reproduces gymnasium's ``MountainCarContinuous-v0`` exactly,
bit for bit, including its number types: gymnasium stores the state in float32
after each step but in float64 right after ``reset``, so the first step of an
episode runs in float64 and the rest in float32. The kernel below mirrors that
with a per-row ``fresh`` flag, which is what lets the batched environment and
gymnasium agree exactly rather than to within rounding.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.envs.classic_control.continuous_mountain_car import Continuous_MountainCarEnv
from gymnasium.vector import AutoresetMode

from surprise_lib.core.checks import no_unknown, positive
from surprise_lib.envs._batched import BatchedClassicEnv

MIN_POSITION = -1.2
MAX_POSITION = 0.6
MAX_SPEED = 0.07
GOAL_POSITION = 0.45
GOAL_REWARD = 100.0
DEFAULT_POWER = 0.0015
_KWARGS = ("power", "render_mode")

OBSERVATION_SPACE = spaces.Box(
    low=np.array([MIN_POSITION, -MAX_SPEED], dtype=np.float32),
    high=np.array([MAX_POSITION, MAX_SPEED], dtype=np.float32),
    dtype=np.float32,
)
ACTION_SPACE = spaces.Box(low=-1.0, high=1.0, shape=(1,), dtype=np.float32)


def _advance_in(pos, vel, force, clipped, power):
    """One step for rows whose state has dtype ``pos.dtype`` (float32 or float64).

    ``force`` is float32; ``clipped`` marks rows where gymnasium's ``min/max``
    replaced it by the Python float +-1.0, which changes the arithmetic type.
    """
    dtype = pos.dtype
    slope = 0.0025 * np.cos((3 * pos).astype(np.float64))  # math.cos in gymnasium: float64
    push = (force * power) - slope.astype(np.float32)  # float32 arithmetic
    if dtype == np.float64:
        push = push.astype(np.float64)
    if clipped.any():
        at_limit = np.sign(force).astype(np.float64) * power - slope  # Python floats: float64
        push = np.where(clipped, at_limit.astype(dtype), push)
    # min/max against the bounds equal gymnasium's "if v > max: v = max" tests.
    vel = np.minimum(np.maximum(vel + push, dtype.type(-MAX_SPEED)), dtype.type(MAX_SPEED))
    pos = np.minimum(np.maximum(pos + vel, dtype.type(MIN_POSITION)), dtype.type(MAX_POSITION))
    vel = np.where((pos == MIN_POSITION) & (vel < 0), dtype.type(0), vel)
    done = (pos >= GOAL_POSITION) & (vel >= 0)
    return pos, vel, done


def mountain_car_step(
    pos: np.ndarray, vel: np.ndarray, fresh: np.ndarray, action: np.ndarray, power: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Advance N cars one step.

    Args:
        pos, vel: (N,) float64 arrays holding gymnasium's state.
        fresh: (N,) bool, True for rows whose last event was a reset.
        action: (N,) float32 forces (clipped to [-1, 1] here).
        power: engine power.

    Returns:
        ``(pos, vel, reward, terminated)``, the new state as float64 arrays of
        float32 values, the sparse reward and the goal flag.
    """
    force = action.astype(np.float32, copy=False)
    clipped = (force < -1.0) | (force > 1.0)
    p32, v32, d32 = _advance_in(
        pos.astype(np.float32), vel.astype(np.float32), force, clipped, power
    )
    if fresh.any():
        p64, v64, d64 = _advance_in(pos, vel, force, clipped, power)
        p32 = np.where(fresh, p64.astype(np.float32), p32)
        v32 = np.where(fresh, v64.astype(np.float32), v32)
        d32 = np.where(fresh, d64, d32)
    reward = np.where(d32, GOAL_REWARD, 0.0)
    return p32.astype(np.float64), v32.astype(np.float64), reward, d32


class SparseMountainCarEnv(Continuous_MountainCarEnv):
    """Continuous MountainCar with the sparse goal reward (registered id
    ``surprise_lib/SparseMountainCar-v0``, 500 steps per episode).

    Args:
        power: engine power, a finite number > 0 (gymnasium's default 0.0015).
        render_mode: ``None`` or ``"rgb_array"``.

    Observation: ``(position, velocity)`` float32. Action: one force in
    [-1, 1] (values outside are clipped, as in gymnasium; actions are cast to
    float32, the action space's type, before the physics).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, power: float = DEFAULT_POWER, render_mode: str | None = None, **unknown):
        no_unknown("SparseMountainCar", unknown, _KWARGS)
        power = positive("power", power)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        super().__init__(render_mode=render_mode)
        self.power = power
        self.observation_space = OBSERVATION_SPACE
        self.action_space = ACTION_SPACE
        self._fresh = np.ones(1, dtype=bool)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = super().reset(seed=seed, options=options)
        self._fresh[:] = True
        return obs, info

    def step(self, action):
        action = np.asarray(action, dtype=np.float32).reshape(1)
        state = np.asarray(self.state, dtype=np.float64)
        pos, vel, reward, done = mountain_car_step(
            state[:1], state[1:], self._fresh, action, self.power
        )
        self._fresh[:] = False
        self.state = np.array([pos[0], vel[0]], dtype=np.float32)
        return self.state.copy(), float(reward[0]), bool(done[0]), False, {}


class SparseMountainCarVectorEnv(BatchedClassicEnv):
    """N sparse MountainCars stepped together in numpy; see :mod:`._batched`.

    ``gym.make_vec("surprise_lib/SparseMountainCar-v0", num_envs=N,
    vectorization_mode="vector_entry_point", power=...)`` builds one.
    """

    _state_names = ("_pos", "_vel", "_fresh")

    def __init__(
        self,
        num_envs: int,
        power: float = DEFAULT_POWER,
        max_episode_steps: int | None = 500,
        render_mode: str | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **unknown,
    ) -> None:
        no_unknown(
            "SparseMountainCar (vector)", unknown, (*_KWARGS, "max_episode_steps", "autoreset_mode")
        )
        if render_mode is not None:
            raise ValueError(
                f"the batched MountainCar does not render; got render_mode={render_mode!r}, "
                "allowed: None (render a single environment instead)"
            )
        self.power = positive("power", power)
        super().__init__(
            num_envs, OBSERVATION_SPACE, ACTION_SPACE, max_episode_steps, autoreset_mode
        )
        self._pos = np.zeros(num_envs)
        self._vel = np.zeros(num_envs)
        self._fresh = np.ones(num_envs, dtype=bool)

    def _check_actions(self, actions: Any) -> np.ndarray:
        actions = np.asarray(actions, dtype=np.float32)
        if actions.shape not in ((self.num_envs, 1), (self.num_envs,)):
            raise ValueError(f"actions must have shape ({self.num_envs}, 1), got {actions.shape}")
        return actions.reshape(self.num_envs)

    def _reset_rows(self, rows, rngs) -> None:
        # Same draw as gymnasium's reset: one uniform per environment.
        self._pos[rows] = [rng.uniform(low=-0.6, high=-0.4) for rng in rngs]
        self._vel[rows] = 0.0
        self._fresh[rows] = True

    def _advance(self, actions, rows):
        pos, vel, reward, done = mountain_car_step(
            self._pos[rows], self._vel[rows], self._fresh[rows], actions, self.power
        )
        self._pos[rows], self._vel[rows] = pos, vel
        self._fresh[rows] = False
        return reward, done

    def _observe(self) -> np.ndarray:
        obs = np.empty((self.num_envs, 2), dtype=np.float32)
        obs[:, 0], obs[:, 1] = self._pos, self._vel
        return obs
