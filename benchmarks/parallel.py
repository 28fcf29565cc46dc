"""Do two runs side by side slow each other down? Measured in one invocation.

For each task it times one run of the full Teacher-Student loop alone, then
two identical runs at once in two processes started the way the runner's
process pool starts its workers (spawned, one torch and one BLAS thread each,
:func:`surprise_lib.experiments.backends.process_pool`), then the same two with torch
left at its default thread count, which is what the pinning prevents. It
prints each run's wall time per epoch and the slow-down of a run that shares
the machine:

  slow-down = (wall time of a run beside another) / (wall time of a run alone)

1.0 means two runs on two cores cost no more than one; 2.0 means the two
fight over one core's worth of work. Keep the machine otherwise idle.

Run: ``.venv/bin/python benchmarks/parallel.py [--epochs N] [--tasks ...]``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

from surprise_lib.experiments.backends import THREAD_VARIABLES

TASKS = {"mountaincar": "mountaincar-power", "cartpole": "cartpole-xlimit",
         "halfcheetah": "halfcheetah-headangle"}  # fmt: skip

CHILD = """
import sys, time, torch
from surprise_lib.engine.teaching import BatchLoop, TeachingConfig
cfg = TeachingConfig(experiment=sys.argv[1], method="ours", epochs=int(sys.argv[2]))
if sys.argv[3] == "pinned":
    torch.set_num_threads(1)
loop = BatchLoop([cfg])  # a run alone, as the runner trains it
loop.epoch()  # warm-up: first calls allocate and compile
start = time.perf_counter()
for _ in range(cfg.epochs):
    loop.epoch()
print(time.perf_counter() - start)
"""


def _launch(experiment: str, epochs: int, pinned: bool) -> subprocess.Popen:
    env = dict(os.environ)
    for name in THREAD_VARIABLES:
        env.pop(name, None)
        if pinned:
            env[name] = "1"
    mode = "pinned" if pinned else "default"
    return subprocess.Popen(
        [sys.executable, "-c", CHILD, experiment, str(epochs), mode],
        env=env,
        stdout=subprocess.PIPE,
        text=True,
    )


def _seconds(processes: list[subprocess.Popen]) -> list[float]:
    out = []
    for p in processes:
        stdout, _ = p.communicate()
        if p.returncode != 0:
            raise RuntimeError(f"a benchmark run failed (exit {p.returncode})")
        out.append(float(stdout.strip().splitlines()[-1]))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--tasks", nargs="+", choices=sorted(TASKS), default=sorted(TASKS))
    args = parser.parse_args()
    print(f"{os.cpu_count()} CPUs; {args.epochs} timed epochs per run after one warm-up\n")
    header = f"{'task':12s} {'alone s/ep':>10s} {'2 pinned':>9s} {'slow-down':>9s} "
    print(header + f"{'2 unpinned':>10s} {'slow-down':>9s}")
    for name in args.tasks:
        experiment = TASKS[name]
        alone = _seconds([_launch(experiment, args.epochs, True)])[0] / args.epochs
        pinned = max(_seconds([_launch(experiment, args.epochs, True) for _ in range(2)]))
        loose = max(_seconds([_launch(experiment, args.epochs, False) for _ in range(2)]))
        pinned, loose = pinned / args.epochs, loose / args.epochs
        print(f"{name:12s} {alone:10.3f} {pinned:9.3f} {pinned / alone:9.2f} "
              f"{loose:10.3f} {loose / alone:9.2f}")  # fmt: skip
        time.sleep(0.5)


if __name__ == "__main__":
    main()
