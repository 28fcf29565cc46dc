"""Training throughput, measured side by side in one run, one torch thread.

For each task at the paper's batch and network sizes it measures env steps
per second (the Teacher's steps; the full loop also steps a Student) of

  (a) our plain TRPO                      (``method="trpo"``)
  (a') the same without its ballast twin  (a lone interactive run)
  (b) our full Teacher-Student loop       (``method="ours"``)
  (c) sb3-contrib's TRPO at its fastest for the same work: 8 environments in
      a DummyVecEnv, n_steps * 8 = the same batch, the same policy and value
      networks, 10 critic epochs of minibatch 64, the same conjugate-gradient
      and line-search settings
  (d) raw environment stepping with a random policy (one gymnasium env, and
      our batched env with as many copies as the training loop uses)

and prints the table with the ratios (a)/(c) and (b)/(c) and the share of
(a)'s and (b)'s wall time spent inside the environments' step (for (b), both
agents' environments). With
``--memory`` it also runs each task long enough to fill the dynamics replay
and reports the peak resident memory of that process.

(a) and (b) are ``teaching.run``, a run alone on the engine as the runner
trains it (its ballast twin included).

Run: ``.venv/bin/python benchmarks/throughput.py [--epochs N] [--memory]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
import warnings

import gymnasium as gym
import numpy as np
import torch

import surprise_lib  # noqa: F401
from surprise_lib.engine import rollout
from surprise_lib.engine.sampler import StackedSampler
from surprise_lib.engine.teaching import TeachingConfig, run_batch
from surprise_lib.envs import CARTPOLE, HALFCHEETAH, MOUNTAINCAR

TASKS = {"mountaincar": MOUNTAINCAR, "cartpole": CARTPOLE, "halfcheetah": HALFCHEETAH}


def config(task: str, method: str, epochs: int) -> TeachingConfig:
    return TeachingConfig(experiment=task, method=method, epochs=epochs)


def ours(task: str, method: str, epochs: int, ballast: bool = True) -> tuple[float, float]:
    """Steps per second of ``run`` (after one warm-up epoch) and MuJoCo's share;
    ``ballast=False``: a lone run without its ballast twin (an interactive run)."""
    env_time = [0.0]
    original_step = StackedSampler.collect

    def timed_collect(self, policy, steps):
        # Time the environment's step by wrapping the vector env's method.
        inner = self.envs.step

        def step(actions):
            start = time.perf_counter()
            out = inner(actions)
            env_time[0] += time.perf_counter() - start
            return out

        self.envs.step = step
        try:
            return original_step(self, policy, steps)
        finally:
            del self.envs.step

    StackedSampler.collect = timed_collect
    try:
        history = run_batch([config(task, method, epochs + 1)], progress=False, ballast=ballast)[0]
    finally:
        StackedSampler.collect = original_step
    steps = history.teacher_env_steps.iloc[-1] - history.teacher_env_steps.iloc[0]
    seconds = history.wall_time_s.iloc[-1] - history.wall_time_s.iloc[0]
    total = history.wall_time_s.iloc[-1]
    return steps / seconds, env_time[0] / total


def sb3_trpo(task: str):
    """sb3-contrib's TRPO at its fastest for the paper's work: 8 environments
    in a DummyVecEnv, n_steps * 8 = the batch, our networks and settings."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    from surprise_lib.chapters.reference import sb3_trpo as configured

    cfg = TeachingConfig(experiment=task, method="trpo")
    n_envs = 8
    envs = make_vec_env(TASKS[task], n_envs=n_envs, seed=0, vec_env_cls=DummyVecEnv)
    return configured(envs, cfg.batch_size // n_envs, cfg.teacher, seed=0)


def sb3(task: str, epochs: int) -> float:
    batch = TeachingConfig(experiment=task).batch_size
    model = sb3_trpo(task)
    model.learn(batch)  # warm-up epoch
    start = time.perf_counter()
    model.learn(batch * epochs, reset_num_timesteps=False)
    return batch * epochs / (time.perf_counter() - start)


def raw(task: str, steps: int) -> tuple[float, float]:
    env = gym.make(TASKS[task])
    env.reset(seed=0)
    env.action_space.seed(0)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    single = steps / (time.perf_counter() - start)
    if task == "halfcheetah":
        return single, float("nan")
    n = TeachingConfig(experiment=task).num_envs
    envs = rollout.make_vec_env(TASKS[task], n)
    envs.reset(seed=0)  # SAME_STEP autoreset, as in training
    envs.action_space.seed(0)
    actions = [envs.action_space.sample() for _ in range(100)]
    start = time.perf_counter()
    for t in range(steps // n):
        envs.step(actions[t % 100])
    return single, (steps // n) * n / (time.perf_counter() - start)


def peak_memory(task: str, epochs: int) -> float:
    """Peak RSS (MiB) of a fresh process running the full loop for ``epochs``."""
    code = (
        "import resource, sys; from surprise_lib.teaching import TeachingConfig, run; "
        f"cfg = TeachingConfig(experiment={task!r}, method='ours', epochs={epochs}); "
        "run(cfg, progress=False); "
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return int(out.stdout.strip().splitlines()[-1]) / 1024


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--epochs", type=int, default=8, help="timed epochs per measurement")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--memory", action="store_true", help="also measure peak memory")
    parser.add_argument("--json", help="write the results to this file")
    args = parser.parse_args()
    torch.set_num_threads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    warnings.filterwarnings("ignore", message="You have specified a mini-batch size")

    results = {}
    for task in args.tasks:
        epochs = max(2, args.epochs // 4) if task == "halfcheetah" else args.epochs
        a, mujoco_share = ours(task, "trpo", epochs)
        a_lone, _ = ours(task, "trpo", epochs, ballast=False)
        b, loop_share = ours(task, "ours", epochs)
        c = sb3(task, epochs)
        d_single, d_batched = raw(task, 20_000)
        results[task] = dict(a=a, a_lone=a_lone, b=b, c=c, d_single=d_single,
                             d_batched=d_batched, a_over_c=a / c, a_lone_over_c=a_lone / c,
                             b_over_c=b / c, mujoco_share=mujoco_share,
                             loop_share=loop_share)  # fmt: skip
        if args.memory:
            fill = 25 if task == "halfcheetah" else 110  # enough epochs to fill a 100k replay
            results[task]["peak_rss_mib"] = peak_memory(task, fill)
        print(f"measured {task}", file=sys.stderr)

    print(
        f"\nenv steps per second, one torch thread, {args.epochs} timed epochs "
        "(HalfCheetah fewer)\n"
    )
    header = f"{'':34s}" + "".join(f"{t:>14s}" for t in results)
    print(header)
    rows = [
        ("(a) our TRPO", "a"),
        ("(a') our TRPO, ballast off", "a_lone"),
        ("(b) our Teacher-Student loop", "b"),
        ("(c) sb3-contrib TRPO, 8 envs", "c"),
        ("(d) raw env, one gymnasium env", "d_single"),
        ("(d) raw env, our batched env", "d_batched"),
        ("(a)/(c)", "a_over_c"),
        ("(a')/(c)", "a_lone_over_c"),
        ("(b)/(c)", "b_over_c"),
        ("share of (a) inside env.step", "mujoco_share"),
        ("share of (b) inside env.step", "loop_share"),
    ]
    if args.memory:
        rows.append(("peak RSS of a run (MiB)", "peak_rss_mib"))
    for label, key in rows:
        cells = []
        for task in results:
            value = results[task].get(key, float("nan"))
            if key.endswith("over_c"):
                cells.append(f"{value:13.2f}x")
            elif key.endswith("_share"):
                cells.append(f"{value:13.0%} ")
            elif np.isnan(value):
                cells.append(f"{'-':>13s} ")
            else:
                cells.append(f"{value:13,.0f} ")
        print(f"{label:34s}" + "".join(cells))
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\nmax RSS of this process: {rss:.0f} MiB")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
