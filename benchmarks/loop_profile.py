"""Where one epoch of the full Teacher-Student loop spends its time, and what
the paper's full reproduction costs, on the default path and on the fast one.

For each task's heterogeneous experiment (``method="ours"``, the paper's batch
and network sizes, one torch thread) it runs the loop twice side by side, the
default autograd path and the explicit-gradient path of
:mod:`surprise_lib.fastmlp` (``fast=True`` everywhere), alternating epoch by
epoch after a warm-up, and prints milliseconds per epoch for each phase:

- the Teacher's and the Student's batches, split into the environments'
  ``step`` and the rest (policy forward passes, action sampling, bookkeeping);
- the Teacher's model fit and the shaped reward (both surprises);
- the TRPO step and the value fit inside the Teacher's update (GAE and the
  rest of the update are "update, other");
- behaviour cloning and the Student's model fit;
- whatever is left of the epoch ("other").

The environments are the batched ones ``make_vec_env`` picks (for
HalfCheetah one ``MjData`` per copy, no gymnasium wrappers); ``--envs sync``
runs every task on gymnasium's SyncVectorEnv of the single environment
instead, as HalfCheetah ran before it was batched, so the two shares of
``env.step`` can be set side by side (the histories are the same either way).

With ``--cost DIR`` it also prints the core-hours of every run of the paper's
sweeps (fig1 to fig4 and model-fidelity, each distinct run once): the wall time
recorded in the manifest of each finished run under DIR (which ran on the
default path), or ``sweeps.estimate_seconds`` for a run not made yet, and the
same divided by the speed-up measured here for the run's task (the full loop's
for ``ours``/``surprise``, plain TRPO's or PPO's for the baselines).

Run: ``.venv/bin/python benchmarks/loop_profile.py [--epochs N] [--tasks ...] [--envs sync]
[--cost results]``.
"""

from __future__ import annotations

import argparse
import functools
import time
from collections import defaultdict
from pathlib import Path

import torch

import surprise_lib  # noqa: F401
from surprise_lib import agent as agent_module
from surprise_lib import costs, results, rollout, sweeps
from surprise_lib import teaching as teaching_module
from surprise_lib.envs import CARTPOLE, HALFCHEETAH, MOUNTAINCAR
from surprise_lib.settings import nest
from surprise_lib.teaching import TeachingConfig, TeachingLoop

EXPERIMENTS = {
    "mountaincar": "mountaincar-power",
    "cartpole": "cartpole-xlimit",
    "halfcheetah": "halfcheetah-headangle",
}
TASK_OF_ENV = {MOUNTAINCAR: "mountaincar", CARTPOLE: "cartpole", HALFCHEETAH: "halfcheetah"}
FAST = {
    "teacher.trpo.fast": True, "teacher.ppo.fast": True, "teacher.value.fast": True,
    "student.fast": True, "dynamics.fast": True,
}  # fmt: skip
PHASES = (
    "teacher env.step", "teacher batch, other", "teacher model fit", "shaped reward",
    "trpo step", "ppo step", "value fit", "update, other", "behaviour cloning",
    "student env.step", "student batch, other", "student model fit", "other",
)  # fmt: skip
PAPER_SWEEPS = ("fig1", "fig2", "fig3", "fig4", "model-fidelity")


def timed(table: dict, name: str, fn):
    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            table[name] += time.perf_counter() - start

    return wrapper


class Profiled:
    """A TeachingLoop whose phases add their time to ``table`` (seconds)."""

    def __init__(self, experiment: str, method: str, fast: bool, envs: str = "batched") -> None:
        changes = {"experiment": experiment, "method": method, **(FAST if fast else {})}
        make = teaching_module.make_vec_env
        if envs == "sync":
            teaching_module.make_vec_env = functools.partial(rollout.make_vec_env, batched=False)
        try:
            self.loop = TeachingLoop(TeachingConfig.from_dict(nest(changes)))
        finally:
            teaching_module.make_vec_env = make
        self.table: dict[str, float] = defaultdict(float)
        self.epochs = 0
        loop, table = self.loop, self.table
        for who in ("teacher", "student"):
            sampler = getattr(loop, f"{who}_sampler")
            model = getattr(loop, f"{who}_model")
            if sampler is not None:
                sampler.envs.step = timed(table, f"{who} env.step", sampler.envs.step)
                sampler.collect = timed(table, f"{who} batch", sampler.collect)
            if model is not None:
                model.fit = timed(table, f"{who} model fit", model.fit)
        loop.teacher.update = timed(table, "update", loop.teacher.update)

    def epoch(self) -> None:
        # The module-level functions the loop calls, swapped in for this epoch only.
        swaps = [
            (teaching_module, "shaped_reward", "shaped reward"),
            (teaching_module, "behaviour_clone", "behaviour cloning"),
            (agent_module, "trpo_step", "trpo step"),
            (agent_module, "ppo_step", "ppo step"),
            (agent_module, "fit_value_function", "value fit"),
        ]
        originals = [getattr(module, name) for module, name, _ in swaps]
        for (module, name, label), fn in zip(swaps, originals, strict=True):
            setattr(module, name, timed(self.table, label, fn))
        start = time.perf_counter()
        try:
            self.loop.epoch()
        finally:
            self.table["epoch"] += time.perf_counter() - start
            for (module, name, _), fn in zip(swaps, originals, strict=True):
                setattr(module, name, fn)
        self.epochs += 1

    def reset(self) -> None:
        self.table.clear()
        self.epochs = 0

    def milliseconds(self) -> dict[str, float]:
        t = {k: v * 1e3 / self.epochs for k, v in self.table.items()}
        out = {name: t.get(name, 0.0) for name in PHASES}
        for who in ("teacher", "student"):
            out[f"{who} batch, other"] = t.get(f"{who} batch", 0.0) - out[f"{who} env.step"]
        inside = out["trpo step"] + out["ppo step"] + out["value fit"]
        out["update, other"] = t.get("update", 0.0) - inside
        named = sum(v for k, v in out.items() if k != "other")
        out["other"] = t["epoch"] - named
        out["epoch"] = t["epoch"]
        return out


def profile(
    experiment: str, method: str, epochs: int, envs: str = "batched"
) -> dict[str, dict[str, float]]:
    """Milliseconds per phase for the default and the fast path, alternating epochs."""
    runs = {
        "default": Profiled(experiment, method, False, envs),
        "fast": Profiled(experiment, method, True, envs),
    }
    for run in runs.values():  # warm-up
        run.epoch()
        run.reset()
    for _ in range(epochs):
        for run in runs.values():
            run.epoch()
    return {name: run.milliseconds() for name, run in runs.items()}


def print_profile(
    task: str, experiment: str, table: dict[str, dict[str, float]], envs: str = "batched"
) -> None:
    default, fast = table["default"], table["fast"]
    print(f"\n{task} ({experiment}, ours, {envs} envs): milliseconds per epoch, one thread")
    print(f"  {'phase':22s} {'default':>9s} {'share':>6s} {'fast':>9s} {'share':>6s}")
    for name in (*PHASES, "epoch"):
        if default[name] == 0.0 and fast[name] == 0.0:
            continue
        print(
            f"  {name:22s} {default[name]:9.1f} {default[name] / default['epoch']:6.1%}"
            f" {fast[name]:9.1f} {fast[name] / fast['epoch']:6.1%}"
        )
    print(f"  speed-up of the fast path: {default['epoch'] / fast['epoch']:.2f}x")


def finished_seconds(root: Path, spec: sweeps.RunSpec) -> float | None:
    """The recorded wall time of spec's run under root, if that very run finished."""
    run_dir = root / spec.path
    if not (run_dir / "manifest.json").exists():
        return None
    try:
        manifest = results.read_manifest(run_dir)
        same = results.read_config(run_dir, manifest) == spec.config
    except results.ResultsError:
        return None
    return manifest.get("wall_time_s") if manifest["status"] == "done" and same else None


def cost(root: Path, speedups: dict[tuple[str, str], float]) -> None:
    distinct: dict[Path, sweeps.RunSpec] = {}
    for name in PAPER_SWEEPS:
        for spec in sweeps.SWEEPS[name].runs():
            distinct.setdefault(spec.path, spec)
    rows: dict[str, list[float]] = {task: [0, 0, 0.0, 0.0] for task in EXPERIMENTS}
    for spec in distinct.values():
        task = TASK_OF_ENV[spec.config.env_id]
        kind = spec.config.method if spec.config.method in ("trpo", "ppo") else "ours"
        measured = finished_seconds(root, spec)
        seconds = measured if measured is not None else costs.estimate_seconds(spec.config)
        row = rows[task]
        row[0] += 1
        row[1] += measured is not None
        row[2] += seconds / 3600
        row[3] += seconds / 3600 / speedups[task, kind]
    rows["all"] = [sum(column) for column in zip(*rows.values(), strict=True)]
    print(f"\nthe paper's full reproduction ({', '.join(PAPER_SWEEPS)}; each distinct run once)")
    print(
        f"  {'task':12s} {'runs':>5s} {'finished':>9s} {'core-h default':>15s} {'core-h fast':>12s}"
    )
    for task, (n, done, before, after) in rows.items():
        print(f"  {task:12s} {n:5d} {done:9d} {before:15.1f} {after:12.1f}")
    print("  (finished runs: their manifests' wall times; the others: sweeps.estimate_seconds)")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--epochs", type=int, default=4, help="timed epochs per path")
    parser.add_argument("--tasks", nargs="+", default=list(EXPERIMENTS), choices=list(EXPERIMENTS))
    parser.add_argument("--cost", type=Path, help="results folder: also print the core-hours")
    parser.add_argument(
        "--envs",
        choices=("batched", "sync"),
        default="batched",
        help="the batched environments (default) or gymnasium's SyncVectorEnv",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    speedups: dict[tuple[str, str], float] = {}
    for task in args.tasks:
        experiment = EXPERIMENTS[task]
        table = profile(experiment, "ours", args.epochs, args.envs)
        print_profile(task, experiment, table, args.envs)
        speedups[task, "ours"] = table["default"]["epoch"] / table["fast"]["epoch"]
        if args.cost:
            for method in ("trpo", "ppo"):
                t = profile(task, method, args.epochs, args.envs)
                speedups[task, method] = t["default"]["epoch"] / t["fast"]["epoch"]
                print(
                    f"  {method} alone on {task}: fast-path speed-up {speedups[task, method]:.2f}x"
                )
    if args.cost:
        if set(args.tasks) != set(EXPERIMENTS):
            parser.error("--cost needs every task (leave out --tasks)")
        cost(args.cost, speedups)


if __name__ == "__main__":
    main()
