"""Raw environment steps per second, single and batched, random actions.

Run: ``.venv/bin/python benchmarks/env_throughput.py``. Prints one table; the
batched environments are measured beside gymnasium's SyncVectorEnv of the
same single environments (the two alternate, best of ``--repeats`` rounds
each), and the ratio is printed. For HalfCheetah (8 and 10 copies, as the
paper's runs use 10) a third row gives ``mujoco.rollout`` stepping every copy
in one C call with nothing else computed: the physics alone, the ceiling a
batched environment heads for. (It cannot carry the solver's warm start from
one call to the next, so it is not gymnasium's trajectory; see
``surprise_lib.envs.half_cheetah``.)
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import mujoco
import mujoco.rollout
import numpy as np

import surprise_lib  # noqa: F401
from surprise_lib.envs import CARTPOLE, HALFCHEETAH, MOUNTAINCAR


def single_rate(env_id: str, steps: int) -> float:
    env = gym.make(env_id)
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(1000)]
    start = time.perf_counter()
    for t in range(steps):
        _, _, term, trunc, _ = env.step(actions[t % 1000])
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - start)


def vector_stepper(env_id: str, num_envs: int, steps: int, mode: str):
    """A function that times ``steps`` steps (over all copies) of one vector env."""
    env = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode=mode)
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(100)]
    iterations = max(1, steps // num_envs)

    def run() -> float:
        start = time.perf_counter()
        for t in range(iterations):
            env.step(actions[t % 100])
        return iterations * num_envs / (time.perf_counter() - start)

    return run


def rollout_stepper(num_envs: int, steps: int):
    """``mujoco.rollout`` of HalfCheetah: every copy, one environment step
    (frame skip 5) per call, from the states the last call returned."""
    env = gym.make(HALFCHEETAH).unwrapped
    model = env.model
    frame_skip = env.frame_skip
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    data = mujoco.MjData(model)
    state = np.empty((num_envs, mujoco.mj_stateSize(model, spec)))
    for i in range(num_envs):
        env.reset(seed=i)
        mujoco.mj_getState(model, env.data, state[i], spec)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(100, num_envs, 1, model.nu))
    pool = mujoco.rollout.Rollout(nthread=0)
    out = np.empty((num_envs, frame_skip, state.shape[1]))
    iterations = max(1, steps // num_envs)

    def run() -> float:
        start = time.perf_counter()
        for t in range(iterations):
            control = np.repeat(actions[t % 100], frame_skip, axis=1)
            pool.rollout(model, data, state, control, state=out)
            state[:] = out[:, -1]
        return iterations * num_envs / (time.perf_counter() - start)

    return run


def best_of(runs: dict, repeats: int) -> dict:
    """Each function's best rate over ``repeats`` rounds, the functions alternating."""
    best = dict.fromkeys(runs, 0.0)
    for _ in range(repeats):
        for name, run in runs.items():
            best[name] = max(best[name], run())
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=50_000, help="env steps per measurement")
    parser.add_argument("--repeats", type=int, default=3, help="alternating rounds per pair")
    args = parser.parse_args()
    rows = []
    for env_id in (MOUNTAINCAR, CARTPOLE, HALFCHEETAH):
        rows.append((env_id, "single", 1, single_rate(env_id, args.steps), np.nan))
        # The MuJoCo task costs ~20x more per step: fewer steps, the same few seconds.
        steps = args.steps // 10 if env_id == HALFCHEETAH else args.steps
        for n in (8, 10) if env_id == HALFCHEETAH else (8, 64):
            runs = {
                "SyncVectorEnv": vector_stepper(env_id, n, steps, "sync"),
                "batched (ours)": vector_stepper(env_id, n, steps, "vector_entry_point"),
            }
            if env_id == HALFCHEETAH:
                runs["mujoco.rollout"] = rollout_stepper(n, steps)
            rates = best_of(runs, args.repeats)
            sync = rates["SyncVectorEnv"]
            for kind, rate in rates.items():
                rows.append(
                    (env_id, kind, n, rate, np.nan if kind == "SyncVectorEnv" else rate / sync)
                )
    print(f"{'environment':38s} {'kind':16s} {'N':>4s} {'steps/s':>12s} {'vs sync':>8s}")
    for env_id, kind, n, rate, ratio in rows:
        ratio_text = "" if np.isnan(ratio) else f"{ratio:7.1f}x"
        print(f"{env_id:38s} {kind:16s} {n:4d} {rate:12,.0f} {ratio_text:>8s}")


if __name__ == "__main__":
    main()
