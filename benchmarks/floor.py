"""How far a batched epoch is from what this CPU can do: its floor and its share of it.

The floor of an epoch is its matrix arithmetic at the rate this core
multiplies the epoch's own largest shape, plus the physics of the epoch's
environment steps:

- the epoch's GFLOP come from torch's profiler (``with_flops=True``), which
  counts the matrix products (``mm``, ``addmm``, ``bmm``, ``baddbmm``) of
  one whole epoch;
- the GEMM rate is ``torch.baddbmm`` timed at the shape that holds most of
  those FLOPs;
- the physics is MuJoCo's ``mj_step`` timed on the task's own model, times
  the epoch's steps (HalfCheetah only; the classic tasks' physics is a few
  numpy operations per step and is left in the "rest").

The epochs and the GEMM rate are timed alternately, ``--rounds`` times, and
the best of each is kept, so that a busy machine slows both alike. The epoch
is also split into its phases (the two samplers, the dynamics fits, the
shaped reward, TRPO, the value fit, behaviour cloning): what is not at the
floor is in one of them.

Run (one torch thread, as the runner trains)::

    .venv/bin/python benchmarks/floor.py --task mountaincar cartpole
    .venv/bin/python benchmarks/floor.py --task halfcheetah --members 4 --rounds 2
"""

from __future__ import annotations

import argparse
import ast
import time
from collections import defaultdict
from contextlib import contextmanager

import torch
from torch.profiler import ProfilerActivity, profile

from surprise_lib.engine import learners
from surprise_lib.engine import loop as engine_loop
from surprise_lib.engine.loop import BatchLoop
from surprise_lib.engine.sampler import StackedSampler
from surprise_lib.engine.teaching import TeachingConfig
from surprise_lib.learning.stacked_dynamics import StackedDynamics

EXPERIMENTS = {
    "mountaincar": "mountaincar-power",
    "cartpole": "cartpole-polemass",
    "halfcheetah": "halfcheetah-headangle",
}
MEMBERS = {"mountaincar": 16, "cartpole": 16, "halfcheetah": 4}
PRODUCTS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm")
# The epoch's phases: functions the loop calls, by the module attribute it calls.
PHASES = {
    "TRPO": (learners, "trpo_steps"),
    "value fit": (learners, "fit_values"),
    "cloning": (engine_loop, "clone_students"),
    "shaped reward": (engine_loop, "shaped_reward"),
    "rollouts": (StackedSampler, "collect"),
    "dynamics fits": (StackedDynamics, "fit"),
}


def loop_of(task: str, members: int) -> BatchLoop:
    configs = [
        TeachingConfig(experiment=EXPERIMENTS[task], seed=s, method="ours" if s % 4 else "surprise")
        for s in range(members)
    ]
    return BatchLoop(configs)


@contextmanager
def phases(table: dict[str, float]):
    """Time every call of the :data:`PHASES` into ``table`` (seconds)."""
    saved = {name: getattr(owner, attr) for name, (owner, attr) in PHASES.items()}

    def timed(name, fn):
        def wrapper(*args, **kwargs):
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                table[name] += time.perf_counter() - start

        return wrapper

    for name, (owner, attr) in PHASES.items():
        setattr(owner, attr, timed(name, saved[name]))
    try:
        yield
    finally:
        for name, (owner, attr) in PHASES.items():
            setattr(owner, attr, saved[name])


def profiled_flops(loop: BatchLoop) -> tuple[float, tuple[int, ...]]:
    """One epoch's FLOPs of matrix products and the (b, m, k, n) shape that holds most."""
    with profile(activities=[ProfilerActivity.CPU], with_flops=True, record_shapes=True) as prof:
        loop.epoch()
    by_shape: dict[tuple, float] = defaultdict(float)
    total = 0.0
    for event in prof.key_averages(group_by_input_shape=True):
        if event.key in PRODUCTS and event.flops:
            total += event.flops
            by_shape[(event.key, str(event.input_shapes))] += event.flops
    key, shapes = max(by_shape, key=by_shape.get)
    return total, gemm_shape(key, ast.literal_eval(shapes))


def gemm_shape(op: str, shapes: list) -> tuple[int, int, int, int]:
    """(batch, m, k, n) of a matrix product from its input shapes."""
    if op in ("aten::bmm", "aten::baddbmm"):
        a, b = (shapes[1], shapes[2]) if op == "aten::baddbmm" else (shapes[0], shapes[1])
        return a[0], a[1], a[2], b[2]
    a, b = (shapes[1], shapes[2]) if op == "aten::addmm" else (shapes[0], shapes[1])
    return 1, a[0], a[1], b[1]


def gemm_rate(shape: tuple[int, int, int, int], seconds: float = 0.3) -> float:
    """FLOP per second of ``torch.baddbmm`` at ``shape`` (b, m, k, n)."""
    b, m, k, n = shape
    x, w, c = torch.randn(b, m, k), torch.randn(b, k, n), torch.randn(b, m, n)
    out = torch.empty(b, m, n)
    calls, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        torch.baddbmm(c, x, w, out=out)
        calls += 1
    return 2.0 * b * m * k * n * calls / (time.perf_counter() - start)


def physics_seconds(loop: BatchLoop) -> float:
    """MuJoCo's time for the epoch's environment steps (0 for the classic tasks)."""
    env = loop.teacher_sampler.envs
    # gymnasium's SyncVectorEnv holds environments; the batched ones are one.
    unwrapped = env.envs[0].unwrapped if hasattr(env, "envs") else env.unwrapped
    model = getattr(unwrapped, "model", None)
    if model is None:
        return 0.0
    import mujoco

    data = mujoco.MjData(model)
    calls, start = 0, time.perf_counter()
    while time.perf_counter() - start < 0.3:
        mujoco.mj_step(model, data)
        calls += 1
    per_step = (time.perf_counter() - start) / calls
    frame_skip = getattr(unwrapped, "frame_skip", 1)
    cfg = loop.settings
    agents = 2 if cfg.has_student else 1
    return per_step * frame_skip * cfg.batch_size * agents * len(loop.configs)


def measure(task: str, members: int, rounds: int) -> dict[str, float]:
    torch.set_num_threads(1)
    loop = loop_of(task, members)
    loop.epoch()  # warm-up: the first fit of a model, the first Student
    flops, shape = profiled_flops(loop)
    best_epoch, best_rate = float("inf"), 0.0
    table: dict[str, float] = defaultdict(float)
    for _ in range(rounds):
        best_rate = max(best_rate, gemm_rate(shape))
        table.clear()
        with phases(table):
            start = time.perf_counter()
            loop.epoch()
            elapsed = time.perf_counter() - start
        if elapsed < best_epoch:
            best_epoch, best_phases = elapsed, dict(table)
    physics = physics_seconds(loop)
    floor = flops / best_rate + physics
    row = {
        "epoch s/member": best_epoch / members,
        "GFLOP/epoch": flops / 1e9,
        "GEMM GFLOP/s": best_rate / 1e9,
        "GEMM shape": shape,
        "physics s": physics,
        "floor s": floor,
        "at the floor": floor / best_epoch,
    }
    row.update({f"{name} share": best_phases.get(name, 0.0) / best_epoch for name in PHASES})
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", nargs="+", choices=list(EXPERIMENTS), default=list(MEMBERS))
    parser.add_argument("--members", type=int, default=None, help="batch size (per task default)")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    for task in args.task:
        members = args.members or MEMBERS[task]
        row = measure(task, members, args.rounds)
        print(f"{EXPERIMENTS[task]}, batch of {members} (ballast on), best of {args.rounds}:")
        for name, value in row.items():
            text = f"{value:.3g}" if isinstance(value, float) else str(value)
            if name.endswith("share") or name == "at the floor":
                text = f"{100 * value:.0f} %"
            print(f"  {name:<22} {text}")
        rest = 1.0 - sum(v for k, v in row.items() if k.endswith("share"))
        print(f"  {'other (Python, GAE)':<22} {100 * rest:.0f} %")


if __name__ == "__main__":
    main()
