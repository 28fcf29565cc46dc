"""Per-member speed of batched training against a run alone, and peak memory.

For each task, every case runs in its own child process (one torch thread,
one BLAS thread) so that its peak resident memory is its own: a run on the
single-run loop that ``teaching.run`` trained before the one engine
(``TeachingLoop``, taken from the last commit that has it,
:data:`surprise_lib.experiments.restore.LAST_SINGLE_LOOP`, in a temporary git worktree),
the engine alone without its ballast member (an
interactive ``run(cfg, ballast=False)``), then batches of 1, 4, 16 and 32
members of the engine with its ballast (a batch of one is ``run(cfg)`` as the
runner trains it; members differ in seed; a quarter are surprise
maximisers). Each child trains ``--warmup`` epochs, then times ``--epochs``
more. The cases run in turn, ``--rounds`` times, and the
median of the rounds is reported, so that a machine whose load changes meets
every case alike. The ratio is the single-run loop's seconds per epoch over the
case's seconds per epoch per member: how many times faster each member trains.

Run: ``.venv/bin/python benchmarks/batch.py --task mountaincar cartpole``
(``--task halfcheetah`` takes several minutes per round).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

from surprise_lib.experiments.rerun import code_at
from surprise_lib.experiments.restore import LAST_SINGLE_LOOP

REPO = Path(__file__).resolve().parents[1]

EXPERIMENTS = {
    "mountaincar": "mountaincar-power",
    "cartpole": "cartpole-polemass",
    "halfcheetah": "halfcheetah-headangle",
}
CHILD = r"""
import json, resource, sys, time, torch
torch.set_num_threads(1)
from surprise_lib.teaching import TeachingConfig  # the same name in the older code
experiment = sys.argv[1]
members, warmup, epochs = (int(a) for a in sys.argv[2:5])
def config(seed):
    method = "surprise" if seed % 4 == 3 else "ours"
    return TeachingConfig(experiment=experiment, seed=seed, method=method)
if members == 0:
    from surprise_lib.teaching import TeachingLoop  # the older code's single-run loop
    loop = TeachingLoop(config(0))
else:
    from surprise_lib.teaching import BatchLoop
    batch = [config(0)] if members < 0 else [config(s) for s in range(members)]
    loop = BatchLoop(batch, ballast=members > 0)
for _ in range(warmup):
    loop.epoch()
start = time.perf_counter()
for _ in range(epochs):
    loop.epoch()
seconds = (time.perf_counter() - start) / epochs / max(members, 1)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
print(json.dumps({"seconds": seconds, "peak_gib": peak}))
"""


def measure(experiment: str, members: int, warmup: int, epochs: int, tree: Path) -> dict:
    """One case in a child process; the single-run loop's (members 0) from ``tree``."""
    code = tree if members == 0 else REPO
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONPATH": str(code)}
    args = [sys.executable, "-c", CHILD, experiment, str(members), str(warmup), str(epochs)]
    out = subprocess.run(args, capture_output=True, text=True, env=env, check=True, cwd=code)
    return json.loads(out.stdout.strip().splitlines()[-1])


def report(task: str, args: argparse.Namespace, tree: Path) -> None:
    """Time every case of ``task`` and print the table."""
    experiment = EXPERIMENTS[task]
    cases = [0, -1, *args.members]
    times: dict[int, list[float]] = {m: [] for m in cases}
    peaks: dict[int, float] = {m: 0.0 for m in cases}
    for _ in range(args.rounds):
        for m in cases:
            result = measure(experiment, m, args.warmup, args.epochs, tree)
            times[m].append(result["seconds"])
            peaks[m] = max(peaks[m], result["peak_gib"])
    alone = statistics.median(times[0])
    print(f"\n{experiment}: seconds per epoch per member (median of {args.rounds} rounds)")
    print(f"{'case':>18} {'s/epoch':>9} {'speed-up':>9} {'peak GiB':>9}")
    for m in cases:
        label = {0: "single-run loop", -1: "alone, no ballast"}.get(m, f"batch of {m}")
        median = statistics.median(times[m])
        print(f"{label:>18} {median:9.3f} {alone / median:8.2f}x {peaks[m]:9.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", nargs="+", choices=sorted(EXPERIMENTS), default=["mountaincar"])
    parser.add_argument("--members", nargs="+", type=int, default=[1, 4, 16, 32])
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--baseline", default=LAST_SINGLE_LOOP,
                        help="the commit whose single-run loop is the baseline")  # fmt: skip
    args = parser.parse_args()
    with code_at(args.baseline) as tree:
        for task in args.task:
            report(task, args, tree)


if __name__ == "__main__":
    main()
