"""How far a batched epoch is from what this CPU can do: its floor and its share of it.

The floor of an epoch is its matrix arithmetic at the rate this core
multiplies the epoch's own shapes, plus the physics of the epoch's
environment steps:

- the epoch's GFLOP are those of every matrix product of one whole epoch,
  shape by shape: the products torch's profiler records (``mm``, ``addmm``,
  ``bmm``, ``baddbmm`` and their in-place forms, such as the ``baddbmm_``
  of TRPO's tangent pass, for which the profiler itself counts no FLOPs),
  each counted as ``2 b m k n``, and the samplers' numpy forward passes,
  which the profiler does not see;
- the GEMM rate is ``torch.baddbmm`` timed at each shape that holds at least
  :data:`SHAPE_SHARE` of those FLOPs. Two floors are printed: "floor s" puts
  every FLOP at the rate of the shape that holds most of them (the largest,
  fastest one: a floor no epoch of smaller shapes can reach), and "floor s,
  each shape" puts each shape's FLOPs at that shape's own rate (the rest at
  the largest shape's);
- the physics is MuJoCo's ``mj_step`` timed on the task's own model, times
  the epoch's steps (HalfCheetah only; the classic tasks' physics is a few
  numpy operations per step and is left in the "rest").

The epochs and the GEMM rate are timed alternately, ``--rounds`` times, and
the best of each is kept, so that a busy machine slows both alike. Beside
the best epoch's share it prints the median round's ("at the floor, median
round", against the same floor): on a machine whose load changes, the gap
between the two shows how much the load moved the epochs. The epoch
is also split into its phases (the two samplers, the dynamics fits, the
shaped reward, TRPO, the value fit, behaviour cloning): what is not at the
floor is in one of them.

Run (one torch thread, as the runner trains)::

    .venv/bin/python benchmarks/floor.py --task mountaincar cartpole
    .venv/bin/python benchmarks/floor.py --task halfcheetah --members 4 --rounds 2

``--before COMMIT`` measures that commit's engine too (in a temporary git
worktree, in child processes alternating with this one) and prints the two
side by side, with the speed-up per member-epoch.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import json
import os
import statistics
import subprocess
import sys
import time
from collections import defaultdict
from contextlib import contextmanager
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile

from surprise_lib.engine import learners
from surprise_lib.engine import loop as engine_loop
from surprise_lib.engine import sampler as engine_sampler
from surprise_lib.engine.loop import BatchLoop
from surprise_lib.engine.sampler import StackedSampler
from surprise_lib.engine.teaching import TeachingConfig
from surprise_lib.learning.stacked_dynamics import StackedDynamics

EXPERIMENTS = {
    "mountaincar": "mountaincar-power",
    "cartpole": "cartpole-polemass",
    "halfcheetah": "halfcheetah-headangle",
}
REPO = Path(__file__).resolve().parents[1]
MEMBERS = {"mountaincar": 16, "cartpole": 16, "halfcheetah": 4}
# Matrix products as the profiler names them, out-of-place and in place.
PRODUCTS = (
    "aten::mm",
    "aten::addmm",
    "aten::addmm_",
    "aten::bmm",
    "aten::baddbmm",
    "aten::baddbmm_",
)
SHAPE_SHARE = 0.002  # a shape with less of the epoch's FLOPs is not timed on its own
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


def profiled_flops(loop: BatchLoop) -> dict[tuple[int, int, int, int], float]:
    """One epoch's FLOPs of matrix products by (b, m, k, n) shape."""
    by_shape: dict[tuple, float] = defaultdict(float)
    with numpy_products(by_shape):
        with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
            loop.epoch()
    for shape, flops in product_flops(prof.key_averages(group_by_input_shape=True)).items():
        by_shape[shape] += flops
    return dict(by_shape)


def product_flops(events) -> dict[tuple[int, int, int, int], float]:
    """The FLOPs ``2 b m k n`` of the matrix products among the profiler's
    ``events`` (grouped by input shape), by shape."""
    by_shape: dict[tuple, float] = defaultdict(float)
    for event in events:
        if event.key in PRODUCTS:
            shape = gemm_shape(event.key, ast.literal_eval(str(event.input_shapes)))
            b, m, k, n = shape
            by_shape[shape] += 2.0 * b * m * k * n * event.count
    return dict(by_shape)


@contextmanager
def numpy_products(by_shape: dict):
    """Count the FLOPs of the samplers' numpy forward passes into ``by_shape``:
    they are matrix products too, but torch's profiler does not see them."""
    original = engine_sampler.numpy_stacked_mlp

    def counting(net, members=None):
        forward = original(net, members)
        widths = [(w.shape[2], w.shape[1]) for w in net.weights]  # (in, out) per layer

        def counted(x):
            for k, n in widths:
                by_shape[(x.shape[0], x.shape[1], k, n)] += 2.0 * x.shape[0] * x.shape[1] * k * n
            return forward(x)

        return counted

    engine_sampler.numpy_stacked_mlp = counting
    try:
        yield
    finally:
        engine_sampler.numpy_stacked_mlp = original


def floors(by_shape: dict, rates: dict, physics: float) -> tuple[float, float]:
    """(floor at the largest shape's rate, floor at each shape's own rate), in
    seconds: ``by_shape`` FLOPs and ``rates`` FLOP/s keyed alike (as strings)."""
    largest = max(by_shape, key=by_shape.get)
    total = sum(by_shape.values())
    each = sum(f / rates.get(shape, rates[largest]) for shape, f in by_shape.items())
    return total / rates[largest] + physics, each + physics


def gemm_shape(op: str, shapes: list) -> tuple[int, int, int, int]:
    """(batch, m, k, n) of a matrix product from its input shapes."""
    # The accumulating forms (addmm, baddbmm, in place or not) take the
    # added matrix first, then the two factors.
    a, b = (shapes[1], shapes[2]) if "add" in op else (shapes[0], shapes[1])
    if "bmm" in op:
        return a[0], a[1], a[2], b[2]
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
    by_shape = profiled_flops(loop)
    flops = sum(by_shape.values())
    shape = max(by_shape, key=by_shape.get)
    timed = [s for s, f in by_shape.items() if f >= SHAPE_SHARE * flops]
    rates: dict[tuple, float] = defaultdict(float)
    best_epoch, epochs = float("inf"), []
    table: dict[str, float] = defaultdict(float)
    for _ in range(rounds):
        for s in timed:  # short timings at the small shapes, as often as the epochs
            rates[s] = max(rates[s], gemm_rate(s, 0.3 if s == shape else 0.05))
        table.clear()
        with phases(table):
            start = time.perf_counter()
            loop.epoch()
            elapsed = time.perf_counter() - start
        epochs.append(elapsed)
        if elapsed < best_epoch:
            best_epoch, best_phases = elapsed, dict(table)
    physics = physics_seconds(loop)
    shape_gflop = {str(s): f / 1e9 for s, f in by_shape.items()}
    shape_rates = {str(s): r / 1e9 for s, r in rates.items()}
    floor, floor_each = floors(shape_gflop, shape_rates, physics)
    row = {
        "epoch s/member": best_epoch / members,
        "GFLOP/epoch": flops / 1e9,
        "GEMM GFLOP/s": rates[shape] / 1e9,
        "GEMM shape": shape,
        "shapes timed": len(timed),
        "physics s": physics,
        "floor s": floor,
        "at the floor": floor / best_epoch,
        "floor s, each shape": floor_each,
        "at the floor, each shape": floor_each / best_epoch,
        "at the floor, median round": floor / statistics.median(epochs),
        "shape GFLOP": shape_gflop,
        "shape GFLOP/s": shape_rates,
    }
    row.update({f"{name} share": best_phases.get(name, 0.0) / best_epoch for name in PHASES})
    return row


def print_row(title: str, row: dict) -> None:
    print(title)
    for name, value in shown(row).items():
        print(f"  {name:<26} {formatted(name, value)}")
    print(f"  {'other (Python, GAE)':<26} {100 * rest(row):.0f} %")


def shown(row: dict) -> dict:
    """The row without its per-shape tables (kept for :func:`shared_limits`)."""
    return {k: v for k, v in row.items() if not k.startswith("shape ")}


def formatted(name: str, value) -> str:
    if name.endswith("share") or name.startswith("at the floor"):
        return f"{100 * value:.0f} %"
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def rest(row: dict) -> float:
    """The epoch's share outside the timed phases (Python between them, GAE)."""
    return 1.0 - sum(v for k, v in row.items() if k.endswith("share"))


def measured_at(tree: Path, task: str, members: int, rounds: int) -> dict:
    """:func:`measure` in a child process on the library of ``tree``."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONPATH": str(tree)}
    args = [sys.executable, str(Path(__file__).resolve()), "--task", task, "--json",
            "--members", str(members), "--rounds", str(rounds)]  # fmt: skip
    out = subprocess.run(args, capture_output=True, text=True, env=env, check=True, cwd=tree)
    return json.loads(out.stdout.strip().splitlines()[-1])


def shared_limits(best: dict[str, dict], every: list[dict], members: int) -> None:
    """Give both engines the machine's best measured limits: the highest GEMM
    rate any child measured at each shape and the shortest physics time (the
    two engines step the same environments), and recompute their floors."""
    rates: dict[str, float] = defaultdict(float)
    for row in every:
        for shape, rate in row["shape GFLOP/s"].items():
            rates[shape] = max(rates[shape], rate)
    physics = min(row["physics s"] for row in every)
    for row in best.values():
        row["GEMM GFLOP/s"] = rates[str(tuple(row["GEMM shape"]))]
        row["physics s"] = physics
        mine = {s: rates[s] for s in row["shape GFLOP/s"]}
        row["floor s"], row["floor s, each shape"] = floors(row["shape GFLOP"], mine, physics)
        epoch = row["epoch s/member"] * members
        row["at the floor"] = row["floor s"] / epoch
        row["at the floor, each shape"] = row["floor s, each shape"] / epoch


def side_by_side(task: str, members: int, rounds: int, before: str, tree: Path) -> None:
    """The floor of ``before``'s engine and of this one, measured alternately."""
    rows = {"before": [], "now": []}
    for _ in range(rounds):
        rows["before"].append(measured_at(tree, task, members, 1))
        rows["now"].append(measured_at(REPO, task, members, 1))
    best = {k: min(v, key=lambda r: r["epoch s/member"]) for k, v in rows.items()}
    shared_limits(best, [row for v in rows.values() for row in v], members)
    for k, v in rows.items():  # each child timed one epoch: the median child's
        median = statistics.median(r["epoch s/member"] for r in v) * members
        best[k]["at the floor, median round"] = best[k]["floor s"] / median
    print(f"{EXPERIMENTS[task]}, batch of {members}, best of {rounds} alternate rounds:")
    print(f"  {'':<26} {'before (' + before[:7] + ')':>18} {'now':>10}")
    for name in shown(best["now"]):
        old, new = best["before"].get(name, ""), best["now"][name]
        print(f"  {name:<26} {formatted(name, old):>18} {formatted(name, new):>10}")
    print(f"  {'other (Python, GAE)':<26} {100 * rest(best['before']):>16.0f} % "
          f"{100 * rest(best['now']):>8.0f} %")  # fmt: skip
    speedup = best["before"]["epoch s/member"] / best["now"]["epoch s/member"]
    print(f"  speed-up per member-epoch: {speedup:.2f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", nargs="+", choices=list(EXPERIMENTS), default=list(MEMBERS))
    parser.add_argument("--members", type=int, default=None, help="batch size (per task default)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument(
        "--before",
        default=None,
        help="also measure the engine of this commit, alternately with this one",
    )
    parser.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    with contextlib.ExitStack() as stack:
        tree = None
        if args.before:
            # Imported here: a child process runs this file on the older library.
            from surprise_lib.experiments.rerun import code_at

            tree = stack.enter_context(code_at(args.before))
        for task in args.task:
            members = args.members or MEMBERS[task]
            if tree is not None:
                side_by_side(task, members, args.rounds, args.before, tree)
                continue
            row = measure(task, members, args.rounds)
            if args.json:
                print(json.dumps(row))
            else:
                print_row(f"{EXPERIMENTS[task]}, batch of {members} (ballast on), "
                          f"best of {args.rounds}:", row)  # fmt: skip


if __name__ == "__main__":
    main()
