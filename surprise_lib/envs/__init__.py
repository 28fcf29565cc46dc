"""The three sparse-reward tasks and the Teacher/Student pairs of the paper.

Importing this module registers, with gymnasium:

- ``surprise_lib/SparseMountainCar-v0`` (``power``)
- ``surprise_lib/CartPoleSwingUp-v0`` (``x_limit``, ``pole_mass``)
- ``surprise_lib/SparseHalfCheetah-v0`` (``head_angle_limit``, ``forward_only``, ``frame_skip``)

each with 500-step episodes. Each also has a batched implementation
registered as its ``vector_entry_point``, equal to gymnasium's
``SyncVectorEnv`` of the single environment step for step (numpy kernels for
the two classic-control tasks, one ``MjData`` per copy for HalfCheetah)::

    gym.make_vec("surprise_lib/CartPoleSwingUp-v0", num_envs=8,
                 vectorization_mode="vector_entry_point", x_limit=2.4)

``EXPERIMENTS`` is the one table of the paper's experiments: each name maps
to the keyword arguments of the Teacher's and the Student's environment and
the environment id. ``IDENTICAL`` holds the three with identical agents,
``HETEROGENEITY`` the Teacher/Student pairs that differ.
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Any, NamedTuple

import numpy as np
import torch
from gymnasium.envs.registration import register, registry

from surprise_lib.envs.cartpole_swingup import CartPoleSwingUpEnv, CartPoleSwingUpVectorEnv
from surprise_lib.envs.half_cheetah import SparseHalfCheetahEnv, SparseHalfCheetahVectorEnv
from surprise_lib.envs.mountain_car import SparseMountainCarEnv, SparseMountainCarVectorEnv

MOUNTAINCAR = "surprise_lib/SparseMountainCar-v0"
CARTPOLE = "surprise_lib/CartPoleSwingUp-v0"
HALFCHEETAH = "surprise_lib/SparseHalfCheetah-v0"
EPISODE_STEPS = 500

_ENVS = {
    MOUNTAINCAR: (
        "surprise_lib.envs.mountain_car:SparseMountainCarEnv",
        "surprise_lib.envs.mountain_car:SparseMountainCarVectorEnv",
    ),
    CARTPOLE: (
        "surprise_lib.envs.cartpole_swingup:CartPoleSwingUpEnv",
        "surprise_lib.envs.cartpole_swingup:CartPoleSwingUpVectorEnv",
    ),
    HALFCHEETAH: (
        "surprise_lib.envs.half_cheetah:SparseHalfCheetahEnv",
        "surprise_lib.envs.half_cheetah:SparseHalfCheetahVectorEnv",
    ),
}

for _env_id, (_entry, _vector_entry) in _ENVS.items():
    if _env_id not in registry:
        register(
            id=_env_id,
            entry_point=_entry,
            vector_entry_point=_vector_entry,
            max_episode_steps=EPISODE_STEPS,
        )


class Heterogeneity(NamedTuple):
    """One Teacher/Student pair: unpacks as ``(teacher_kwargs, student_kwargs, env_id)``."""

    teacher_kwargs: MappingProxyType
    student_kwargs: MappingProxyType
    env_id: str


def _pair(teacher: dict[str, Any], student: dict[str, Any], env_id: str) -> Heterogeneity:
    return Heterogeneity(MappingProxyType(teacher), MappingProxyType(student), env_id)


HETEROGENEITY: MappingProxyType[str, Heterogeneity] = MappingProxyType(
    {
        # A weaker engine: 2/3 of gymnasium's power.
        "mountaincar-power": _pair({"power": 0.0015}, {"power": 0.001}, MOUNTAINCAR),
        # A shorter track (the paper's values).
        "cartpole-xlimit": _pair({"x_limit": 3.6}, {"x_limit": 2.4}, CARTPOLE),
        # A heavier pole, on the Teacher's track.
        "cartpole-polemass": _pair({"pole_mass": 0.1}, {"pole_mass": 0.12}, CARTPOLE),
        # The Student may not pitch its torso beyond 1 rad.
        "halfcheetah-headangle": _pair(
            {"head_angle_limit": None}, {"head_angle_limit": 1.0}, HALFCHEETAH
        ),
        # The track limits of the authors' code, a second preset.
        "cartpole-xlimit-code": _pair({"x_limit": 2.4}, {"x_limit": 1.2}, CARTPOLE),
    }
)
IDENTICAL: MappingProxyType[str, Heterogeneity] = MappingProxyType(
    {
        "mountaincar": _pair({}, {}, MOUNTAINCAR),
        "cartpole": _pair({}, {}, CARTPOLE),
        "halfcheetah": _pair({}, {}, HALFCHEETAH),
    }
)
EXPERIMENTS: MappingProxyType[str, Heterogeneity] = MappingProxyType({**IDENTICAL, **HETEROGENEITY})

__all__ = [
    "CARTPOLE",
    "EPISODE_STEPS",
    "EXPERIMENTS",
    "HALFCHEETAH",
    "HETEROGENEITY",
    "IDENTICAL",
    "MOUNTAINCAR",
    "CartPoleSwingUpEnv",
    "CartPoleSwingUpVectorEnv",
    "Heterogeneity",
    "SparseHalfCheetahEnv",
    "SparseHalfCheetahVectorEnv",
    "SparseMountainCarEnv",
    "SparseMountainCarVectorEnv",
]


def vector_state(envs: Any) -> dict[str, Any]:
    """The state of a vector env made by :func:`surprise_lib.engine.rollout.make_vec_env`,
    for checkpoints: a batched env saves its arrays and generators; a
    ``SyncVectorEnv`` of MuJoCo copies saves each copy's positions,
    velocities, simulation time, episode clock and start-state generator."""
    if hasattr(envs, "get_state"):
        return _to_torch({"kind": "batched", "state": envs.get_state()})
    copies = []
    for env in envs.envs:
        data = env.unwrapped.data
        copies.append(
            {
                "qpos": data.qpos.copy(),
                "qvel": data.qvel.copy(),
                "time": float(data.time),
                # The solver warm-starts from the last step's accelerations.
                "qacc_warmstart": data.qacc_warmstart.copy(),
                "elapsed": _time_limit(env)._elapsed_steps,
                "rng": env.unwrapped.np_random.bit_generator.state,
            }
        )
    return _to_torch({"kind": "sync", "copies": copies, "autoreset": envs._autoreset_envs.copy()})


def load_vector_state(envs: Any, state: dict[str, Any]) -> None:
    """Restore what :func:`vector_state` saved into an env built the same way,
    or a ``SyncVectorEnv``'s HalfCheetah state into the batched HalfCheetah
    (a checkpoint written before HalfCheetah was batched)."""
    state = _to_numpy(state)
    if state["kind"] == "batched":
        envs.set_state(state["state"])
        return
    if len(state["copies"]) != envs.num_envs:
        raise ValueError(
            f"saved state holds {len(state['copies'])} copies, this env {envs.num_envs}"
        )
    if isinstance(envs, SparseHalfCheetahVectorEnv):
        envs.load_sync_copies(state["copies"], state["autoreset"])
        return
    for env, saved in zip(envs.envs, state["copies"], strict=True):
        base = env.unwrapped
        base.set_state(saved["qpos"], saved["qvel"])
        base.data.time = saved["time"]
        base.data.qacc_warmstart[:] = saved["qacc_warmstart"]
        _time_limit(env)._elapsed_steps = saved["elapsed"]
        base.np_random.bit_generator.state = saved["rng"]
    envs._autoreset_envs[:] = state["autoreset"]


def _time_limit(env: Any) -> Any:
    while not hasattr(env, "_elapsed_steps"):
        env = env.env
    return env


# Checkpoints are read with torch.load(weights_only=True), which accepts
# tensors but not numpy arrays: the environments' arrays travel as tensors.
def _to_torch(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(obj.copy())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {k: _to_torch(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_to_torch(v) for v in obj]
    return obj


def _to_numpy(obj: Any) -> Any:
    if isinstance(obj, torch.Tensor):
        return obj.numpy().copy()
    if isinstance(obj, dict):
        return {k: _to_numpy(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_to_numpy(v) for v in obj]
    return obj
