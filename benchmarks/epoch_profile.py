"""Where one TRPO epoch spends its time: ours beside sb3-contrib's, one thread.

For a task at the paper's batch size it times, over several epochs after a
warm-up, the phases of our epoch (collecting the batch, GAE, the TRPO policy
step, the value-function fit) and sb3-contrib's two phases (collect_rollouts
and train, configured as in ``throughput.py``), and prints milliseconds per
epoch. The value-function fit is the same work in both (10 epochs of
minibatch-64 Adam steps over the batch), which bounds how far apart the two
totals can be.

Run: ``.venv/bin/python benchmarks/epoch_profile.py --task cartpole``.
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict

import torch

import surprise_lib  # noqa: F401
from surprise_lib import agent as agent_module
from surprise_lib.agent import PolicyLearner
from surprise_lib.rollout import Sampler, make_vec_env
from surprise_lib.teaching import TeachingConfig

TASKS = {
    "mountaincar": "surprise_lib/SparseMountainCar-v0",
    "cartpole": "surprise_lib/CartPoleSwingUp-v0",
    "halfcheetah": "surprise_lib/SparseHalfCheetah-v0",
}


def timed(table: dict, name: str, fn):
    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        out = fn(*args, **kwargs)
        table[name] += time.perf_counter() - start
        return out

    return wrapper


def ours(task: str, epochs: int) -> dict[str, float]:
    cfg = TeachingConfig(experiment=task, method="trpo")
    envs = make_vec_env(TASKS[task], cfg.num_envs)
    learner = PolicyLearner(envs.single_observation_space, envs.single_action_space, cfg.teacher)
    sampler = Sampler(envs, action_seed=0, reset_seed=0)
    table: dict[str, float] = defaultdict(float)
    originals = {
        name: getattr(agent_module, name) for name in ("gae", "trpo_step", "fit_value_function")
    }
    for warm in (True, False):
        table.clear()
        for name, fn in originals.items():
            setattr(agent_module, name, timed(table, name, fn))
        for _ in range(1 if warm else epochs):
            start = time.perf_counter()
            batch = sampler.collect(learner.policy, cfg.batch_size // cfg.num_envs)
            table["collect"] += time.perf_counter() - start
            start = time.perf_counter()
            learner.update(batch)
            table["update (all)"] += time.perf_counter() - start
    for name, fn in originals.items():
        setattr(agent_module, name, fn)
    return {k: v / epochs * 1e3 for k, v in table.items()}


def sb3(task: str, epochs: int) -> dict[str, float]:
    from throughput import sb3_trpo  # the same configuration as the throughput table

    batch = TeachingConfig(experiment=task).batch_size
    model = sb3_trpo(task)
    model.learn(batch)
    table: dict[str, float] = defaultdict(float)
    model.collect_rollouts = timed(table, "collect_rollouts", model.collect_rollouts)
    model.train = timed(table, "train", model.train)
    model.learn(batch * epochs, reset_num_timesteps=False)
    return {k: v / epochs * 1e3 for k, v in table.items()}


def main() -> None:
    import warnings

    warnings.filterwarnings("ignore", message="You have specified a mini-batch size")
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--task", choices=list(TASKS), default="cartpole")
    parser.add_argument("--epochs", type=int, default=10)
    args = parser.parse_args()
    torch.set_num_threads(1)
    mine, theirs = ours(args.task, args.epochs), sb3(args.task, args.epochs)
    batch = TeachingConfig(experiment=args.task).batch_size
    print(f"{args.task}: milliseconds per epoch of {batch} env steps, one thread")
    print("  ours")
    for name in ("collect", "gae", "trpo_step", "fit_value_function", "update (all)"):
        print(f"    {name:22s} {mine[name]:8.1f}")
    print(f"    {'total':22s} {mine['collect'] + mine['update (all)']:8.1f}")
    print("  sb3-contrib")
    for name, value in theirs.items():
        print(f"    {name:22s} {value:8.1f}")
    print(f"    {'total':22s} {sum(theirs.values()):8.1f}")


if __name__ == "__main__":
    main()
