"""Sparse HalfCheetah: gymnasium's ``HalfCheetah-v5`` with a distance-only reward.

The dynamics are gymnasium's own MuJoCo model and step (frame skip 5, so one
step is 0.05 s), wrapped rather than copied. The wrapper replaces the dense
running reward by a sparse one, 1 on every step where the root is more than
5 m from the origin (``|qpos[0]| > 5``, either direction, as in the authors'
code) and 0 otherwise, with no control cost.

Knobs. ``head_angle_limit`` (radians, or ``None`` for no limit) ends the
episode as soon as the torso pitch ``|qpos[2]|`` exceeds it: the paper's
Student may not tip its head more than 1 rad, while its Teacher may flip
freely. ``forward_only=True`` rewards only ``qpos[0] > 5`` and
``frame_skip=1`` makes one step 0.01 s: together they give the sparser task of
VIME, which the paper cites, where the defaults give the authors' code's.

Observation. gymnasium's default v5 observation (17 numbers) leaves out the
root x position, so the reward is not a function of the observation alone;
the dense reward, the position and the pitch are reported in ``info``.

Batched. :class:`SparseHalfCheetahVectorEnv` (the registered id's
``vector_entry_point``) runs N copies in one process without gymnasium's
per-copy wrappers: one ``MjModel``, one ``MjData`` per copy, each advanced by
``mj_step`` exactly as gymnasium's step advances its own, so every copy keeps
its solver warm start and the results equal ``SyncVectorEnv``'s bit for bit;
observations, rewards, terminations and ``info`` are then computed for all
copies at once in numpy. (``mujoco.rollout`` steps many copies in one C call,
but it restarts each call from a given warm start and returns none, so the
copies would drift from gymnasium's by solver rounding within a few steps.)
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv
from gymnasium.envs.mujoco.mujoco_env import expand_model_path
from gymnasium.vector import AutoresetMode

from surprise_lib.core.checks import integer, is_real, no_unknown, positive, positive_or_none
from surprise_lib.envs._batched import BatchedClassicEnv

DISTANCE = 5.0
MODEL_FILE = "half_cheetah.xml"  # HalfCheetah-v5's model, shipped with gymnasium
# HalfCheetah-v5's dense reward: forward velocity minus 0.1 * |action|^2.
FORWARD_REWARD_WEIGHT = 1.0
CTRL_COST_WEIGHT = 0.1
_KNOBS = ("head_angle_limit", "forward_only", "frame_skip", "reset_noise_scale")
_KWARGS = (*_KNOBS, "render_mode", "width", "height")


def _checked_knobs(
    head_angle_limit: Any, forward_only: Any, frame_skip: Any, reset_noise_scale: Any
) -> tuple[float | None, bool, int, float]:
    """The four task knobs in normal form, or a ValueError naming the bad one
    (shared by the single and the batched environment, so both say the same)."""
    head_angle_limit = positive_or_none("head_angle_limit", head_angle_limit)
    if not isinstance(forward_only, bool):
        raise ValueError(f"forward_only must be True or False, got {forward_only!r}")
    if is_real(frame_skip) and float(frame_skip).is_integer():
        frame_skip = int(frame_skip)
    frame_skip = integer("frame_skip", frame_skip)
    reset_noise_scale = positive("reset_noise_scale", reset_noise_scale)
    return head_angle_limit, forward_only, frame_skip, reset_noise_scale


def _check_finite(action: Any) -> None:
    """MuJoCo would only warn about a NaN or infinite control and step with
    the control zeroed; refuse it instead."""
    if not np.isfinite(action).all():
        raise ValueError(
            f"actions must be finite numbers (no NaN or infinity), got {np.asarray(action)!r}"
        )


class SparseHalfCheetahEnv(gym.Wrapper):
    """HalfCheetah-v5 with the sparse distance reward (registered id
    ``surprise_lib/SparseHalfCheetah-v0``, 500 steps per episode).

    Args:
        head_angle_limit: ``None`` (no limit) or the largest allowed torso
            pitch in radians, > 0 (the paper's Student: 1.0).
        forward_only: ``False`` pays while ``|qpos[0]| > 5`` (the authors'
            code), ``True`` only while ``qpos[0] > 5`` (VIME's task).
        frame_skip: MuJoCo steps of 0.01 s per environment step, a whole
            number >= 1 (HalfCheetah-v5's and the authors' code's 5; VIME's 1;
            1.0 is taken as 1, so the command line's numbers work).
        reset_noise_scale: HalfCheetah-v5's start-state noise (default 0.1).
        render_mode: ``None`` or ``"rgb_array"`` (headless with ``MUJOCO_GL=egl``),
            seen by the model's ``track`` camera, which follows the torso.
        width, height: size of rendered frames in pixels.
    """

    def __init__(
        self,
        head_angle_limit: float | None = None,
        forward_only: bool = False,
        frame_skip: int = 5,
        reset_noise_scale: float = 0.1,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        **unknown: Any,
    ) -> None:
        no_unknown("SparseHalfCheetah", unknown, _KWARGS)
        self.head_angle_limit, self.forward_only, frame_skip, reset_noise_scale = _checked_knobs(
            head_angle_limit, forward_only, frame_skip, reset_noise_scale
        )
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        super().__init__(
            HalfCheetahEnv(
                frame_skip=frame_skip,
                reset_noise_scale=reset_noise_scale,
                render_mode=render_mode,
                width=width,
                height=height,
                # The model's camera that follows the torso: a free camera would
                # watch a running cheetah leave the picture within seconds.
                camera_name="track" if render_mode == "rgb_array" else None,
            )
        )

    def step(self, action):
        _check_finite(action)
        obs, dense_reward, terminated, truncated, info = self.env.step(action)
        qpos = self.env.unwrapped.data.qpos
        x, pitch = float(qpos[0]), float(qpos[2])
        reward = 1.0 if (x if self.forward_only else abs(x)) > DISTANCE else 0.0
        if self.head_angle_limit is not None and abs(pitch) > self.head_angle_limit:
            terminated = True
        info = {**info, "dense_reward": dense_reward, "torso_pitch": pitch}
        return obs, reward, terminated, truncated, info


def _data_field(name: str) -> property:
    """One MjData field of every copy as an (N, ...) array (read and written
    whole: what :meth:`SparseHalfCheetahVectorEnv.get_state` saves)."""

    def get(self) -> np.ndarray:
        return np.array([getattr(data, name) for data in self._datas])

    def set(self, value: np.ndarray) -> None:
        for data, row in zip(self._datas, value, strict=True):
            if name == "time":
                data.time = float(row)
            else:
                getattr(data, name)[:] = row
        self._read_state(range(self.num_envs))

    return property(get, set)


_QPOS_QVEL = mujoco.mjtState.mjSTATE_QPOS | mujoco.mjtState.mjSTATE_QVEL


class SparseHalfCheetahVectorEnv(BatchedClassicEnv):
    """N sparse HalfCheetahs in one process, equal to ``SyncVectorEnv`` of the
    single environment step for step (see the module docstring and
    :mod:`._batched`).

    ``gym.make_vec("surprise_lib/SparseHalfCheetah-v0", num_envs=N,
    vectorization_mode="vector_entry_point", head_angle_limit=1.0)`` builds
    one; the knobs are the single environment's. It does not render: render a
    single environment instead.

    ``info`` holds the single environment's keys (``x_position``,
    ``x_velocity``, ``reward_forward``, ``reward_ctrl``, ``dense_reward``,
    ``torso_pitch``; after a reset only ``x_position``), laid out as
    ``SyncVectorEnv`` lays them out.
    """

    _state_names = ("_qpos", "_qvel", "_time", "_qacc_warmstart")
    _qpos = _data_field("qpos")
    _qvel = _data_field("qvel")
    _time = _data_field("time")
    # The solver starts from the last step's accelerations: part of the state.
    _qacc_warmstart = _data_field("qacc_warmstart")

    def __init__(
        self,
        num_envs: int,
        head_angle_limit: float | None = None,
        forward_only: bool = False,
        frame_skip: int = 5,
        reset_noise_scale: float = 0.1,
        max_episode_steps: int | None = 500,
        render_mode: str | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **unknown: Any,
    ) -> None:
        no_unknown(
            "SparseHalfCheetah (vector)",
            unknown,
            (*_KNOBS, "render_mode", "max_episode_steps", "autoreset_mode"),
        )
        if render_mode is not None:
            raise ValueError(
                f"the batched SparseHalfCheetah does not render; got render_mode={render_mode!r}, "
                "allowed: None (render a single environment instead)"
            )
        self.head_angle_limit, self.forward_only, self.frame_skip, self.reset_noise_scale = (
            _checked_knobs(head_angle_limit, forward_only, frame_skip, reset_noise_scale)
        )
        # As gymnasium's MujocoEnv builds it (its offscreen buffer size aside,
        # which only rendering reads).
        self.model = mujoco.MjModel.from_xml_path(expand_model_path(MODEL_FILE))
        model = self.model
        self.dt = model.opt.timestep * self.frame_skip
        fresh = mujoco.MjData(model)
        self._init_qpos = fresh.qpos.ravel().copy()
        self._init_qvel = fresh.qvel.ravel().copy()
        low, high = model.actuator_ctrlrange.copy().astype(np.float32).T
        super().__init__(
            num_envs,
            spaces.Box(-np.inf, np.inf, shape=(model.nq - 1 + model.nv,), dtype=np.float64),
            spaces.Box(low=low, high=high, dtype=np.float32),
            max_episode_steps,
            autoreset_mode,
        )
        self._datas = [mujoco.MjData(model) for _ in range(self.num_envs)]
        # Every copy's qpos and qvel side by side (read after each change);
        # the observation is this row without its first entry, the root x.
        self._qv = np.zeros((self.num_envs, model.nq + model.nv))
        self._q = self._qv[:, : model.nq]
        self._info: dict[str, np.ndarray] = {}

    def _read_state(self, rows) -> None:
        for i in rows:
            mujoco.mj_getState(self.model, self._datas[i], self._qv[i], _QPOS_QVEL)

    def _check_actions(self, actions: Any) -> np.ndarray:
        actions = np.asarray(actions)
        shape = (self.num_envs, self.model.nu)
        if actions.shape != shape:
            raise ValueError(
                f"actions must have shape {shape} (one row of {self.model.nu} torques per copy), "
                f"got {actions.shape}"
            )
        if actions.dtype.kind != "f":
            actions = actions.astype(np.float64)
        _check_finite(actions)
        return actions

    def _reset_rows(self, rows, rngs) -> None:
        # gymnasium's MujocoEnv.reset and HalfCheetah-v5's reset_model, copy by copy.
        model, scale = self.model, self.reset_noise_scale
        for i, rng in zip(rows, rngs, strict=True):
            data = self._datas[i]
            mujoco.mj_resetData(model, data)
            data.qpos[:] = self._init_qpos + rng.uniform(low=-scale, high=scale, size=model.nq)
            data.qvel[:] = self._init_qvel + scale * rng.standard_normal(model.nv)
            mujoco.mj_forward(model, data)
        self._read_state(rows)

    def _advance(self, actions, rows):
        model, datas, frame_skip, qv = self.model, self._datas, self.frame_skip, self._qv
        mj_step, mj_get_state = mujoco.mj_step, mujoco.mj_getState
        indices = range(self.num_envs) if isinstance(rows, slice) else rows
        x_before = self._q[rows, 0].copy()
        for action, i in zip(actions, indices, strict=True):
            data = datas[i]
            data.ctrl[:] = action
            mj_step(model, data, nstep=frame_skip)
            mj_get_state(model, data, qv[i], _QPOS_QVEL)
        # gymnasium then calls mj_rnePostConstraint, which fills only derived
        # force fields that nothing here (nor the next step) reads.
        x = self._q[rows, 0].copy()
        pitch = self._q[rows, 2].copy()
        x_velocity = (x - x_before) / self.dt
        reward_forward = FORWARD_REWARD_WEIGHT * x_velocity
        # In the actions' own type, as gymnasium's np.sum over one action.
        ctrl_cost = CTRL_COST_WEIGHT * np.square(actions).sum(axis=1)
        values = {
            "x_position": x,
            "x_velocity": x_velocity,
            "reward_forward": reward_forward,
            "reward_ctrl": -ctrl_cost,
            "dense_reward": reward_forward - ctrl_cost,
            "torso_pitch": pitch,
        }
        if isinstance(rows, slice):
            self._info = values
        else:
            self._info = {}
            for key, value in values.items():
                self._info[key] = np.zeros(self.num_envs, dtype=value.dtype)
                self._info[key][rows] = value
        reward = ((x if self.forward_only else np.abs(x)) > DISTANCE).astype(np.float64)
        if self.head_angle_limit is None:
            terminated = np.zeros(len(x), dtype=bool)
        else:
            terminated = np.abs(pitch) > self.head_angle_limit
        return reward, terminated

    def _step_info(self) -> dict[str, np.ndarray]:
        return self._info

    def _reset_info(self) -> dict[str, np.ndarray]:
        return {"x_position": self._q[:, 0].copy()}

    def _observe(self) -> np.ndarray:
        return self._qv[:, 1:].copy()

    def load_sync_copies(self, copies: list[dict[str, Any]], autoreset: np.ndarray) -> None:
        """Continue from the state :func:`surprise_lib.envs.vector_state` saved
        of a ``SyncVectorEnv`` of the single environment (checkpoints written
        before this class existed), as that env would have continued."""
        if len(copies) != self.num_envs:
            raise ValueError(f"saved state holds {len(copies)} copies, this env {self.num_envs}")
        self.set_state(
            {
                "arrays": {
                    "_qpos": np.stack([c["qpos"] for c in copies]),
                    "_qvel": np.stack([c["qvel"] for c in copies]),
                    "_time": np.array([c["time"] for c in copies], dtype=np.float64),
                    "_qacc_warmstart": np.stack([c["qacc_warmstart"] for c in copies]),
                },
                "elapsed": np.array([c["elapsed"] for c in copies], dtype=np.int64),
                "needs_reset": np.asarray(autoreset, dtype=bool),
                "started": True,
                "rngs": [c["rng"] for c in copies],
            }
        )
