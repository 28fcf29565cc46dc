"""Is our PPO baseline a fair PPO? stable-baselines3's PPO on our cart-pole swing-up.

Chapter 8 finds that our PPO baseline earns reward on the identical cart-pole
swing-up on 8 of 10 seeds, where the paper's PPO fails. A bug that made our
PPO stronger than a standard one would explain that. This study trains
``stable_baselines3.PPO``, set up with our networks and PPO settings
(:func:`surprise_lib.chapters.reference.sb3_ppo`), on the same task for the same 200
epochs of 1000 steps, and compares it with the committed ``cartpole`` PPO runs
of ``surprise-lib sweep fig1``.

Each seed's per-epoch returns go to ``<out>/seed<k>.csv`` as it finishes;
seeds already there are skipped, so an interrupted study resumes. The summary
uses whatever seeds exist.

Run: ``.venv/bin/python studies/sb3_ppo_cartpole.py [--seeds 0 1 ...] [--summary-only]``
(about 5 minutes of one core per seed).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import pandas as pd
import torch

from surprise_lib.analysis import verdicts as analysis
from surprise_lib.chapters.reference import sb3_ppo_history
from surprise_lib.experiments import results

HERE = Path(__file__).resolve().parent
EPOCHS = 200


def run_seeds(out: Path, seeds: list[int]) -> None:
    import stable_baselines3

    for seed in seeds:
        path = out / f"seed{seed}.csv"
        if path.exists():
            print(f"seed {seed}: done already")
            continue
        start = time.perf_counter()
        history = sb3_ppo_history("cartpole", seed=seed, epochs=EPOCHS)
        results.write_atomic(path, history.to_csv(index=False))
        print(f"seed {seed}: {time.perf_counter() - start:.0f} s", flush=True)
    about = {"stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__,
             "experiment": "cartpole", "epochs": EPOCHS, "batch_size": 1000, "num_envs": 2,
             "git_commit": results._git("rev-parse", "HEAD")}  # fmt: skip
    results.write_atomic(out / "about.json", json.dumps(about, indent=1) + "\n")


def read_seeds(out: Path) -> pd.DataFrame:
    frames = []
    for path in sorted(out.glob("seed*.csv")):
        table = pd.read_csv(path)
        if list(table.columns) != ["epoch", "teacher_return", "episodes"] or len(table) != EPOCHS:
            raise ValueError(f"{path} is not a {EPOCHS}-epoch history of this study")
        frames.append(table.assign(seed=int(path.stem.removeprefix("seed"))))
    if not frames:
        raise ValueError(f"no seed*.csv in {out}; run the study first")
    table = pd.concat(frames, ignore_index=True)
    return table.assign(experiment="cartpole", method="sb3-ppo", variant="default")


def summary(out: Path, results_root: Path) -> pd.DataFrame:
    theirs = analysis.per_seed(read_seeds(out), "teacher_return")
    runs = results.load(results_root)
    runs = runs[(runs.experiment == "cartpole") & (runs.variant == "default")]
    first = read_seeds(out).query("teacher_return > 0").groupby("seed").epoch.min()
    ours = {m: analysis.per_seed(runs[runs.method == m], "teacher_return") for m in ("ppo", "ours")}
    rows = {}
    arms = {"stable-baselines3 PPO": theirs, "our PPO": ours["ppo"],
            "our balancing Teacher": ours["ours"]}  # fmt: skip
    for label, stat in arms.items():
        r = analysis.success_rate(stat)
        rows[label] = {"earning reward": f"{r['successes']}/{r['seeds']}",
                       "95% interval": f"[{r['low']:.2f}, {r['high']:.2f}]",
                       "final return": f"{stat.mean():.1f} ± {stat.std():.1f}"}  # fmt: skip
    print(pd.DataFrame(rows).T.to_string())
    print("first rewarded epoch of stable-baselines3's PPO, per seed:", first.to_dict())
    if len(theirs) >= 2:
        c = analysis.compare(ours["ppo"], theirs)
        print(f"our PPO - stable-baselines3's: {c.difference:+.1f} [{c.low:+.1f}, {c.high:+.1f}],"
              f" Welch p = {c.p_value:.3f}")  # fmt: skip
    return pd.DataFrame(rows).T


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    parser.add_argument("--out", type=Path, default=HERE / "sb3_ppo_cartpole")
    parser.add_argument("--results", type=Path, default=HERE.parent / "results")
    parser.add_argument("--summary-only", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if not args.summary_only:
        run_seeds(args.out, args.seeds)
    summary(args.out, args.results)


if __name__ == "__main__":
    main()
