"""The Fidelity notes' measured departures, recomputed from the runs.

Each study of ``book/fidelity`` asks whether one departure from the authors'
code explains a gap between the paper and our runs: the dynamics model on
MountainCar (sweep ``model-fidelity``), the cart-pole's upright test
(``cartpole-angle``), its track (``cartpole-track``), a trusted PPO
(``studies/sb3_ppo_cartpole.py``). The functions here turn their runs into
the page's tables; the page reads them, so no number on it is typed by hand.

A run's statistic is the book's: the mean over its last ``last`` epochs
(:func:`surprise_lib.core.stats.per_seed`). A Teacher "earns reward" when any
epoch of its run was rewarded, and is "at the goal" when its last-epochs mean
is above zero.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from surprise_lib.core.stats import Comparison, compare, per_seed, success_rate

__all__ = [
    "ModelStudy",
    "first_rewarded_epoch",
    "learner_rows",
    "model_table",
    "power_of_ten",
    "read_sb3",
    "variant_table",
]

LAST = 20


def first_rewarded_epoch(runs: pd.DataFrame, column: str = "teacher_return") -> pd.Series:
    """Per run (experiment, method, variant, seed): the first epoch whose
    ``column`` is above zero; NaN for a run that never earned reward."""
    keys = ["experiment", "method", "variant", "seed"]
    rewarded = runs[runs[column] > 0].groupby(keys)["epoch"].min()
    every = runs.groupby(keys)["epoch"].min()
    return rewarded.reindex(every.index).astype(float)


def _spread(values: pd.Series) -> str:
    return f"{values.mean():.1f} ± {values.std(ddof=1):.1f}"


def _counted(first: pd.Series) -> str:
    return f"{int(first.notna().sum())} of {len(first)}"


def _median(first: pd.Series) -> str:
    value = first.median()
    return "never" if np.isnan(value) else f"{value:g}"


def variant_table(
    runs: pd.DataFrame, methods: list[str], variants: tuple[str, str], *, last: int = LAST
) -> pd.DataFrame:
    """One row per method with runs in both ``variants`` (the study's one,
    then the default it is set against): Teachers that earned reward, their
    median first rewarded epoch, the final Teacher return (mean ± standard
    deviation of the per-seed statistic) in each variant, and the difference
    (first minus second) with its bootstrap 95 % interval and Welch's p."""
    late = per_seed(runs, "teacher_return", last)
    first = first_rewarded_epoch(runs)
    rows = []
    for method in methods:
        arms = [late.xs((method, v), level=("method", "variant")) for v in variants]
        found = [first.xs((method, v), level=("method", "variant")) for v in variants]
        if min(len(a) for a in arms) < 2:
            continue
        c = compare(*arms)
        a, b = variants
        rows.append({
            "method": method,
            f"earning reward, {a}": _counted(found[0]),
            f"earning reward, {b}": _counted(found[1]),
            f"median first rewarded epoch, {a}": _median(found[0]),
            f"median first rewarded epoch, {b}": _median(found[1]),
            f"final return, {a}": _spread(arms[0]),
            f"final return, {b}": _spread(arms[1]),
            "difference [95 % CI]": f"{c.difference:+.1f} [{c.low:+.1f}, {c.high:+.1f}]",
            "Welch p": round(c.p_value, 2),
        })  # fmt: skip
    return pd.DataFrame(rows).set_index("method")


def _rate(values: pd.Series) -> str:
    r = success_rate(values)
    return f"{r['successes']}/{r['seeds']} [{r['low']:.2f}, {r['high']:.2f}]"


def model_table(runs: pd.DataFrame, models: dict[str, str], *, last: int = LAST) -> pd.DataFrame:
    """The dynamics-model study: one row per model variant (``models`` maps a
    variant to its name) and method, with the Teachers and Students at the
    goal (Wilson 95 % interval), and the median and 95th percentile of the
    Student surprise (KL, nats) and the median penalty η_S · KL per step, over
    every epoch of every seed."""
    teacher = per_seed(runs, "teacher_return", last)
    student = per_seed(runs, "student_return", last)
    rows = []
    for variant, name in models.items():
        for method in sorted(runs.method.unique()):
            arm = runs[(runs.variant == variant) & (runs.method == method)]
            if arm.empty:
                continue
            key = (method, variant)
            kl = arm.student_surprise
            rows.append({
                "dynamics model": name, "method": method,
                "Teacher at the goal": _rate(teacher.xs(key, level=("method", "variant"))),
                "Student at the goal": _rate(student.xs(key, level=("method", "variant"))),
                "median Student surprise (nats)": float(kl.median()),
                "95th percentile (nats)": float(kl.quantile(0.95)),
                "median penalty η_S·KL": float((arm.eta_student * kl).median()),
            })  # fmt: skip
    return pd.DataFrame(rows).set_index(["dynamics model", "method"])


@dataclass(frozen=True)
class ModelStudy:
    """The dynamics-model study's numbers, read once for every page that
    quotes them (the Fidelity notes and chapter 9): the runs of
    ``model-fidelity``, a balancing (``ours``) and a surprise-maximising arm
    per model variant. Build it with :meth:`of`."""

    runs: pd.DataFrame
    late: pd.Series  # per seed: the mean Teacher return over the last epochs
    first: pd.Series  # per seed: the first rewarded epoch (NaN: never)

    @classmethod
    def of(cls, runs: pd.DataFrame, *, last: int = LAST) -> ModelStudy:
        late = per_seed(runs, "teacher_return", last).droplevel("experiment")
        return cls(runs, late, first_rewarded_epoch(runs).droplevel("experiment"))

    def arm(self, method: str, variant: str) -> pd.Series:
        """One arm's per-seed statistic, indexed by seed."""
        return self.late.xs((method, variant), level=("method", "variant"))

    def held(self, method: str, variant: str) -> tuple[int, int]:
        """(Teachers at the goal late on, seeds) of one arm."""
        values = self.arm(method, variant)
        return int((values > 0).sum()), len(values)

    def failed(self, method: str, variant: str) -> pd.Series:
        """The first rewarded epoch of each seed of one arm that was not at
        the goal late on, indexed by seed (NaN: it never found the goal)."""
        late = self.arm(method, variant)
        first = self.first.xs((method, variant), level=("method", "variant"))
        return first.loc[late[late <= 0].index]

    def held_over(self, method: str, variants: list[str]) -> tuple[int, int]:
        """:meth:`held` summed over ``variants``."""
        counts = [self.held(method, v) for v in variants]
        return sum(k for k, _ in counts), sum(n for _, n in counts)

    def median_kl(self, variant: str) -> float:
        """The balancing arm's median Student surprise over every epoch and seed."""
        arm = self.runs[(self.runs.method == "ours") & (self.runs.variant == variant)]
        return float(arm.student_surprise.median())

    def median_penalty(self, variant: str) -> float:
        """The balancing arm's median Student-surprise penalty per step,
        η_S · KL, over every epoch and seed."""
        arm = self.runs[(self.runs.method == "ours") & (self.runs.variant == variant)]
        return float((arm.eta_student * arm.student_surprise).median())

    def gap(self, variant: str) -> Comparison:
        """Balancing against surprise-maximising Teachers under one model."""
        return compare(self.arm("ours", variant), self.arm("surprise", variant))

    def fisher(self, variant: str, other: str) -> float:
        """Fisher's exact p of the balancing Teachers' goal shares under two models."""
        from scipy.stats import fisher_exact

        (k_a, n_a), (k_b, n_b) = self.held("ours", variant), self.held("ours", other)
        return float(fisher_exact([[k_a, n_a - k_a], [k_b, n_b - k_b]]).pvalue)


def power_of_ten(x: float) -> str:
    """``x`` > 0 as LaTeX ``$m \\times 10^{e}$`` with a whole mantissa, for prose."""
    e = math.floor(math.log10(x))
    m = round(x / 10**e)
    if m == 10:
        m, e = 1, e + 1
    return f"${m} \\times 10^{{{e}}}$"


def read_sb3(folder: str | Path) -> pd.DataFrame:
    """The stable-baselines3 PPO study's runs (``seed<k>.csv`` with columns
    epoch, teacher_return, episodes, and ``about.json``) as a long table in
    the layout of :func:`surprise_lib.experiments.results.load`: experiment ``cartpole``,
    method ``sb3-ppo``, variant ``default``."""
    folder = Path(folder)
    about = json.loads((folder / "about.json").read_text(encoding="utf8"))
    frames = []
    for path in sorted(folder.glob("seed*.csv"), key=lambda p: int(p.stem[4:])):
        frame = pd.read_csv(path)
        missing = {"epoch", "teacher_return"} - set(frame.columns)
        if missing:
            raise ValueError(f"{path}: no column {', '.join(sorted(missing))}")
        frames.append(frame.assign(seed=int(path.stem[4:])))
    if not frames:
        raise ValueError(f"{folder}: no seed*.csv runs")
    table = pd.concat(frames, ignore_index=True)
    return table.assign(experiment=about["experiment"], method="sb3-ppo", variant="default")


def learner_rows(runs: pd.DataFrame, names: dict[str, str], *, last: int = LAST) -> pd.DataFrame:
    """One row per method of ``runs`` named in ``names`` (method -> learner's
    name): Teachers that earned reward with the Wilson 95 % interval of that
    share, the final return and the median first rewarded epoch."""
    late = per_seed(runs, "teacher_return", last)
    first = first_rewarded_epoch(runs)
    rows = []
    for method, name in names.items():
        found = first.xs(method, level="method")
        earned = pd.Series((found.notna()).astype(float).to_numpy())
        r = success_rate(earned)
        rows.append({
            "learner": name,
            "Teachers earning reward": f"{r['successes']} / {r['seeds']}",
            "95 % interval": f"[{r['low']:.2f}, {r['high']:.2f}]",
            "final return": _spread(late.xs(method, level="method")),
            "median first rewarded epoch": _median(found),
        })  # fmt: skip
    return pd.DataFrame(rows).set_index("learner")
