"""The runs behind chapter 5's exercise solutions, on the engine as the chapter runs.

Exercise 1 races three MountainCar Teachers (plain TRPO, the surprise Teacher
with the book's sharp model, the surprise Teacher with the authors' model) on
seeds 0 to 9 for the chapter's 25 epochs; exercise 2 changes the surprise
Teacher's weight eta0_T on one seed. Each run is the chapter's: one
``BatchLoop([cfg], ballast=False)``. For every run this study records the
first epoch with an episode at the flag and how many of the epochs had one, in
``<out>/<case>.json`` as it finishes; cases already there are skipped, so an
interrupted study resumes. The solutions' tables are printed from those files.

Run: ``.venv/bin/python studies/ch5_exercises.py [--summary-only]``
(about 15 seconds of one core per run, 33 runs).
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import torch

from surprise_lib.engine.config import TeachingConfig
from surprise_lib.engine.loop import BatchLoop
from surprise_lib.experiments import results
from surprise_lib.learning.dynamics import AUTHORS_MODEL, BOOK_MODEL

HERE = Path(__file__).resolve().parent
EPOCHS = 25  # the chapter's
TEACHERS = {  # exercise 1's three Teachers: method and dynamics model
    "trpo": ("trpo", BOOK_MODEL),
    "surprise-book": ("surprise", BOOK_MODEL),
    "surprise-authors": ("surprise", AUTHORS_MODEL),
}
WEIGHTS = (0.1, 0.01, 0.001)  # exercise 2's eta0_T, on seed 6
WEIGHT_SEED = 6


def flag_epochs(cfg: TeachingConfig) -> dict:
    """The first epoch with an episode at the flag (None: never) and how many had one."""
    loop = BatchLoop([cfg], ballast=False)
    hits = [e for e in range(cfg.epochs) if loop.epoch()[0]["teacher_success_rate"] > 0]
    return {"first": hits[0] if hits else None, "epochs": len(hits)}


def cases() -> dict[str, TeachingConfig]:
    """Every run of the study, by the name of its file."""
    out = {}
    for name, (method, model) in TEACHERS.items():
        for seed in range(10):
            out[f"{name}-seed{seed}"] = TeachingConfig(
                experiment="mountaincar", method=method, seed=seed, epochs=EPOCHS, dynamics=model
            )
    for eta in WEIGHTS:
        out[f"surprise-book-eta{eta}-seed{WEIGHT_SEED}"] = TeachingConfig(
            experiment="mountaincar", method="surprise", seed=WEIGHT_SEED, epochs=EPOCHS,
            dynamics=BOOK_MODEL, eta0_teacher=eta,
        )  # fmt: skip
    return out


def run(out: Path) -> None:
    torch.set_num_threads(1)
    out.mkdir(parents=True, exist_ok=True)
    for name, cfg in cases().items():
        path = out / f"{name}.json"
        if path.exists():
            continue
        record = {**flag_epochs(cfg), "config": cfg.to_dict()}
        record.update(cpu=results._cpu(), python=platform.python_version())
        record["code_fingerprint"] = results.code_fingerprint()
        results.write_atomic(path, json.dumps(record, indent=1) + "\n")
        print(name, record["first"], record["epochs"], flush=True)


def summary(out: Path) -> str:
    """The two solutions' numbers as Markdown."""
    got = {p.stem: json.loads(p.read_text()) for p in sorted(out.glob("*.json"))}

    def cell(name: str) -> str:
        r = got.get(name)
        if r is None:
            return "(not run) | (not run)"
        return f"{'never' if r['first'] is None else r['first']} | {r['epochs']}"

    head = "| seed | " + " | ".join(f"{t}: first | epochs" for t in TEACHERS) + " |"
    lines = [head, "|---" * (1 + 2 * len(TEACHERS)) + "|"]
    for seed in range(10):
        lines.append(f"| {seed} | " + " | ".join(cell(f"{t}-seed{seed}") for t in TEACHERS) + " |")
    lines.append("")
    for eta in WEIGHTS:
        lines.append(f"eta0_T = {eta}, seed {WEIGHT_SEED}: first | epochs = "
                     + cell(f"surprise-book-eta{eta}-seed{WEIGHT_SEED}"))  # fmt: skip
    cpus = sorted({r["cpu"] for r in got.values()})
    prints = sorted({r["code_fingerprint"] for r in got.values()})
    lines.append(f"\n{len(got)} runs on {', '.join(cpus)}; code {', '.join(prints)}")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=HERE / "ch5_exercises")
    parser.add_argument("--summary-only", action="store_true")
    args = parser.parse_args()
    if not args.summary_only:
        run(args.out)
    print(summary(args.out))


if __name__ == "__main__":
    main()
