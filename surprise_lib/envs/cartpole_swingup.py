"""CartPole swing-up: the pole starts hanging down and must be swung up and held.

Physics are gymnasium's ``CartPole-v1`` equations (Barto, Sutton and Anderson
1983, as corrected by Florian 2007) with explicit Euler steps of 0.02 s, a
1.0 kg cart, a pole of half-length 0.5 m and pushes of +-10 N. Two things
differ from ``CartPole-v1``:

- The pole starts *down* (angle pi +- 0.05, the rest of the state +- 0.05) and
  the episode does not end when the pole falls; it ends only when the cart
  leaves its track, ``|x| > x_limit``.
- The reward is sparse: 1 on every step where the pole is within 12 degrees of
  upright and the cart is on its track, else 0.

``raw_angle=True`` tests "upright" as the authors' code does, on the angle
never wrapped (it starts at -pi), so only a pole within 12 degrees of angle 0
counts: one swung up the other way (-2 pi), or turned over a full time
since, does not. The physics and observations are the same either way.

Knobs. ``x_limit`` is the half-length of the track (the paper's Teacher has
3.6 m, its Student 2.4 m). ``pole_mass`` changes the pole's mass; the total
mass and the mass-length product are recomputed from it, so the physics stay
those of a real heavier pole (the authors' code changed the mass alone).

Observation. ``(x, x_dot, cos(theta), sin(theta), theta_dot)``, theta = 0
upright. A swing-up policy turns the pole over and over, so a raw angle would
grow without bound and two identical poses would look different to a learned
dynamics model; cos and sin are smooth, bounded and the same for the same
pose. Inside, the angle is kept wrapped to [-pi, pi).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.envs.classic_control.cartpole import CartPoleEnv
from gymnasium.vector import AutoresetMode

from surprise_lib.core.checks import no_unknown, positive
from surprise_lib.envs._batched import BatchedClassicEnv

GRAVITY = 9.8
CART_MASS = 1.0
HALF_LENGTH = 0.5
# Metres of picture beyond each end of the track: the pole's full length.
RENDER_MARGIN = 2 * HALF_LENGTH
FORCE_MAG = 10.0
TAU = 0.02
UPRIGHT_RAD = 12 * 2 * math.pi / 360  # within 12 degrees of upright
UPRIGHT_COS = math.cos(UPRIGHT_RAD)
DEFAULT_X_LIMIT = 3.6
DEFAULT_POLE_MASS = 0.1
_KWARGS = ("x_limit", "pole_mass", "raw_angle", "render_mode")

OBSERVATION_SPACE = spaces.Box(
    low=np.array([-np.inf, -np.inf, -1.0, -1.0, -np.inf], dtype=np.float32),
    high=np.array([np.inf, np.inf, 1.0, 1.0, np.inf], dtype=np.float32),
    dtype=np.float32,
)
ACTION_SPACE = spaces.Discrete(2)


def wrap_angle(theta: np.ndarray) -> np.ndarray:
    """Map angles to [-pi, pi)."""
    return (theta + np.pi) % (2 * np.pi) - np.pi


def cartpole_step(
    state: np.ndarray,
    action: np.ndarray,
    pole_mass: float,
    x_limit: float,
    raw_angle: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Advance N cart-poles one Euler step.

    Args:
        state: (N, 4) float64 ``(x, x_dot, theta, theta_dot)``.
        action: (N,) integers, 1 pushes right, 0 pushes left.
        pole_mass: pole mass in kg; total mass and mass-length follow from it.
        x_limit: half-length of the track in metres.
        raw_angle: keep the angle unwrapped and reward only |angle| <= 12 degrees.

    Returns:
        ``(next_state, reward, terminated)``, the angle wrapped unless ``raw_angle``.
    """
    x, x_dot, theta, theta_dot = state.T
    total_mass = CART_MASS + pole_mass
    polemass_length = pole_mass * HALF_LENGTH
    force = np.where(action == 1, FORCE_MAG, -FORCE_MAG)
    cos, sin = np.cos(theta), np.sin(theta)
    temp = (force + polemass_length * np.square(theta_dot) * sin) / total_mass
    theta_acc = (GRAVITY * sin - cos * temp) / (
        HALF_LENGTH * (4.0 / 3.0 - pole_mass * np.square(cos) / total_mass)
    )
    x_acc = temp - polemass_length * theta_acc * cos / total_mass
    new = np.empty_like(state)
    new[:, 0] = x + TAU * x_dot
    new[:, 1] = x_dot + TAU * x_acc
    new[:, 2] = theta + TAU * theta_dot
    new[:, 3] = theta_dot + TAU * theta_acc
    on_track = np.abs(new[:, 0]) <= x_limit
    if raw_angle:
        upright = np.abs(new[:, 2]) <= UPRIGHT_RAD
    else:
        new[:, 2] = wrap_angle(new[:, 2])
        upright = np.cos(new[:, 2]) >= UPRIGHT_COS
    reward = (on_track & upright).astype(np.float64)
    return new, reward, ~on_track


def observe(state: np.ndarray) -> np.ndarray:
    """(N, 4) physical state -> (N, 5) float32 observation."""
    x, x_dot, theta, theta_dot = state.T
    return np.stack([x, x_dot, np.cos(theta), np.sin(theta), theta_dot], axis=1).astype(np.float32)


def _start_state(rng: np.random.Generator, raw_angle: bool = False) -> np.ndarray:
    """The pole hanging down: angle pi (wrapped) or -pi (raw), the same pose."""
    state = rng.uniform(low=-0.05, high=0.05, size=(4,))
    state[2] = state[2] - np.pi if raw_angle else wrap_angle(state[2] + np.pi)
    return state


def _check_raw_angle(raw_angle: Any) -> bool:
    if not isinstance(raw_angle, bool | np.bool_):
        raise ValueError(f"raw_angle must be True or False, got {raw_angle!r}")
    return bool(raw_angle)


class CartPoleSwingUpEnv(CartPoleEnv):
    """Sparse-reward cart-pole swing-up (registered id
    ``surprise_lib/CartPoleSwingUp-v0``, 500 steps per episode).

    Args:
        x_limit: half-length of the track in metres, > 0 (default 3.6).
        pole_mass: pole mass in kg, > 0 (default 0.1).
        raw_angle: test "upright" on the unwrapped angle, as the authors'
            code does (default False: on the wrapped angle).
        render_mode: ``None`` or ``"rgb_array"``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        x_limit: float = DEFAULT_X_LIMIT,
        pole_mass: float = DEFAULT_POLE_MASS,
        raw_angle: bool = False,
        render_mode: str | None = None,
        **unknown,
    ) -> None:
        no_unknown("CartPoleSwingUp", unknown, _KWARGS)
        x_limit = positive("x_limit", x_limit)
        pole_mass = positive("pole_mass", pole_mass)
        self.raw_angle = _check_raw_angle(raw_angle)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        super().__init__(render_mode=render_mode)
        # Keep the parent's attributes consistent: its renderer reads them. The
        # renderer draws the track from -x_threshold to +x_threshold, so a cart
        # at the end of its track would be cut in half at the picture's edge;
        # a margin of one pole length keeps cart and pole inside the picture.
        # (Only the renderer reads x_threshold; the physics use x_limit.)
        self.x_limit = x_limit
        self.x_threshold = x_limit + RENDER_MARGIN
        self.masspole = pole_mass
        self.total_mass = CART_MASS + pole_mass
        self.polemass_length = pole_mass * HALF_LENGTH
        self.observation_space = OBSERVATION_SPACE
        self.action_space = ACTION_SPACE

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super(CartPoleEnv, self).reset(seed=seed)
        self.state = _start_state(self.np_random, self.raw_angle)
        return observe(self.state[None])[0], {}

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"action must be 0 or 1, got {action!r}")
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        new, reward, terminated = cartpole_step(
            np.asarray(self.state)[None],
            np.asarray([action]),
            self.masspole,
            self.x_limit,
            self.raw_angle,
        )
        self.state = new[0]
        return observe(new)[0], float(reward[0]), bool(terminated[0]), False, {}


class CartPoleSwingUpVectorEnv(BatchedClassicEnv):
    """N cart-pole swing-ups stepped together in numpy; see :mod:`._batched`."""

    _state_names = ("_state",)

    def __init__(
        self,
        num_envs: int,
        x_limit: float = DEFAULT_X_LIMIT,
        pole_mass: float = DEFAULT_POLE_MASS,
        raw_angle: bool = False,
        max_episode_steps: int | None = 500,
        render_mode: str | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **unknown,
    ) -> None:
        no_unknown(
            "CartPoleSwingUp (vector)", unknown, (*_KWARGS, "max_episode_steps", "autoreset_mode")
        )
        if render_mode is not None:
            raise ValueError(
                f"the batched CartPoleSwingUp does not render; got render_mode={render_mode!r}, "
                "allowed: None (render a single environment instead)"
            )
        self.x_limit = positive("x_limit", x_limit)
        self.pole_mass = positive("pole_mass", pole_mass)
        self.raw_angle = _check_raw_angle(raw_angle)
        super().__init__(
            num_envs, OBSERVATION_SPACE, ACTION_SPACE, max_episode_steps, autoreset_mode
        )
        self._state = np.zeros((num_envs, 4))

    def _check_actions(self, actions: Any) -> np.ndarray:
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,):
            raise ValueError(f"actions must have shape ({self.num_envs},), got {actions.shape}")
        # (min, max) rather than np.isin: this check runs on every step.
        if not np.issubdtype(actions.dtype, np.integer) or actions.min() < 0 or actions.max() > 1:
            raise ValueError(f"actions must be integers 0 or 1, got {actions!r}")
        return actions

    def _reset_rows(self, rows, rngs) -> None:
        for i, rng in zip(rows, rngs, strict=True):
            self._state[i] = _start_state(rng, self.raw_angle)

    def _advance(self, actions, rows):
        new, reward, terminated = cartpole_step(
            self._state[rows], actions, self.pole_mass, self.x_limit, self.raw_angle
        )
        self._state[rows] = new
        return reward, terminated

    def _observe(self) -> np.ndarray:
        return observe(self._state)
