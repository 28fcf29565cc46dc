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
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv

from surprise_lib.checks import integer, is_real, no_unknown, positive, positive_or_none

DISTANCE = 5.0
_KWARGS = (
    "head_angle_limit",
    "forward_only",
    "frame_skip",
    "reset_noise_scale",
    "render_mode",
    "width",
    "height",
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
        render_mode: ``None`` or ``"rgb_array"`` (headless with ``MUJOCO_GL=egl``).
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
        self.head_angle_limit = positive_or_none("head_angle_limit", head_angle_limit)
        if not isinstance(forward_only, bool):
            raise ValueError(f"forward_only must be True or False, got {forward_only!r}")
        self.forward_only = forward_only
        if is_real(frame_skip) and float(frame_skip).is_integer():
            frame_skip = int(frame_skip)
        frame_skip = integer("frame_skip", frame_skip)
        reset_noise_scale = positive("reset_noise_scale", reset_noise_scale)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        super().__init__(
            HalfCheetahEnv(
                frame_skip=frame_skip,
                reset_noise_scale=reset_noise_scale,
                render_mode=render_mode,
                width=width,
                height=height,
            )
        )

    def step(self, action):
        obs, dense_reward, terminated, truncated, info = self.env.step(action)
        qpos = self.env.unwrapped.data.qpos
        x, pitch = float(qpos[0]), float(qpos[2])
        reward = 1.0 if (x if self.forward_only else abs(x)) > DISTANCE else 0.0
        if self.head_angle_limit is not None and abs(pitch) > self.head_angle_limit:
            terminated = True
        info = {**info, "dense_reward": dense_reward, "torso_pitch": pitch}
        return obs, reward, terminated, truncated, info
