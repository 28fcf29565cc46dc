"""Raw environment steps per second, single and batched, random actions.

Run: ``.venv/bin/python benchmarks/env_throughput.py``. Prints one table; the
batched classic-control environments are measured beside gymnasium's
SyncVectorEnv of the same single environments, and the ratio is printed.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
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


def vector_rate(env_id: str, num_envs: int, steps: int, mode: str) -> float:
    env = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode=mode)
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(100)]
    iterations = max(1, steps // num_envs)
    start = time.perf_counter()
    for t in range(iterations):
        env.step(actions[t % 100])
    return iterations * num_envs / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=50_000, help="env steps per measurement")
    args = parser.parse_args()
    rows = []
    for env_id in (MOUNTAINCAR, CARTPOLE, HALFCHEETAH):
        rows.append((env_id, "single", 1, single_rate(env_id, args.steps), np.nan))
        if env_id == HALFCHEETAH:
            continue
        for n in (8, 64):
            sync = vector_rate(env_id, n, args.steps, "sync")
            ours = vector_rate(env_id, n, args.steps, "vector_entry_point")
            rows.append((env_id, "SyncVectorEnv", n, sync, np.nan))
            rows.append((env_id, "batched (ours)", n, ours, ours / sync))
    print(f"{'environment':38s} {'kind':16s} {'N':>4s} {'steps/s':>12s} {'vs sync':>8s}")
    for env_id, kind, n, rate, ratio in rows:
        ratio_text = "" if np.isnan(ratio) else f"{ratio:7.1f}x"
        print(f"{env_id:38s} {kind:16s} {n:4d} {rate:12,.0f} {ratio_text:>8s}")


if __name__ == "__main__":
    main()
