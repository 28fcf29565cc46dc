"""TRPO's line search on the members still searching against every member at every try.

A batch's members decide at different tries of the line search (some at the
first, some at the fifteenth, some never), and a search that evaluates the
whole stack at every try runs until the last one has decided. The engine
evaluates only the members still searching (``trpo.searching``). This
script takes one epoch's TRPO inputs of a batch as the engine trains it,
then times ``trpo_steps`` on them both ways, alternately, and keeps the best
of each: the engine's, and the same code with ``trpo.searching`` returning
every member while any is searching (the search as it was). It prints both
times, their ratio, the member-evaluations each made, and whether the two
gave the same bits (they must).

Run (one torch thread, as the runner trains)::

    .venv/bin/python benchmarks/line_search.py --task mountaincar cartpole
    .venv/bin/python benchmarks/line_search.py --task halfcheetah --members 4
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from floor import EXPERIMENTS, MEMBERS, loop_of  # noqa: E402

from surprise_lib.engine import learners  # noqa: E402
from surprise_lib.learning import trpo  # noqa: E402


def every_member(decided: torch.Tensor) -> torch.Tensor | None:
    """The search as it was: the whole stack while any member searches."""
    return None if bool(decided.all()) else torch.arange(decided.numel())


def captured_inputs(task: str, members: int, epochs: int) -> tuple:
    """The TRPO inputs of the last of ``epochs`` epochs of a batch of ``members``."""
    loop = loop_of(task, members)
    seen = []
    engine_step = learners.trpo_steps

    def spy(policy, obs, act, adv, settings):
        seen.append((copy.deepcopy(policy), obs.clone(), act.clone(), adv.clone(), settings))
        return engine_step(policy, obs, act, adv, settings)

    learners.trpo_steps = spy
    try:
        for _ in range(epochs):
            loop.epoch()
    finally:
        learners.trpo_steps = engine_step
    return seen[-1]


def timed(inputs: tuple, searching) -> tuple[float, torch.Tensor, list[torch.Tensor], int]:
    """One TRPO step on a copy of the captured policy with ``searching`` as the
    line search's choice of members: seconds, backtracks, the new parameters
    and the member-evaluations made."""
    policy, obs, act, adv, settings = inputs
    policy = copy.deepcopy(policy)
    evaluations = 0
    engine_choice = trpo.searching

    def counted(decided):
        nonlocal evaluations
        rows = searching(decided)
        evaluations += 0 if rows is None else rows.numel()
        return rows

    trpo.searching = counted
    try:
        start = time.perf_counter()
        stats = trpo.trpo_steps(policy, obs, act, adv, settings)
        seconds = time.perf_counter() - start
    finally:
        trpo.searching = engine_choice
    return seconds, stats.backtracks, [p.detach().clone() for p in policy.parameters()], evaluations


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", nargs="+", choices=list(EXPERIMENTS), default=["mountaincar"])
    parser.add_argument("--members", type=int, default=None, help="batch size (per task default)")
    parser.add_argument("--epochs", type=int, default=3, help="epochs trained before the capture")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    for task in args.task:
        members = args.members or MEMBERS[task]
        inputs = captured_inputs(task, members, args.epochs)
        best = {"searching": float("inf"), "every member": float("inf")}
        results = {}
        for _ in range(args.rounds):
            for name, choice in (("searching", trpo.searching), ("every member", every_member)):
                seconds, *results[name] = timed(inputs, choice)
                best[name] = min(best[name], seconds)
        (b_new, p_new, e_new), (b_old, p_old, e_old) = results["searching"], results["every member"]
        same = torch.equal(b_new, b_old) and all(map(torch.equal, p_new, p_old))
        print(f"{EXPERIMENTS[task]}, batch of {members} (ballast on), epoch {args.epochs}:")
        print(f"  backtracks per member      {b_new.tolist()}")
        print(f"  member-evaluations         {e_old} every member, {e_new} searching only")
        print(f"  TRPO step, every member    {best['every member']:.3f} s")
        print(f"  TRPO step, searching only  {best['searching']:.3f} s")
        print(f"  speed-up of the step       {best['every member'] / best['searching']:.2f}x")
        print(f"  same bits                  {same}")


if __name__ == "__main__":
    main()
