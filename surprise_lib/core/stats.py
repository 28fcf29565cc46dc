"""One number per seed, and two arms compared: the statistics the claims rest on.

A run is judged on the mean of a column over its last epochs
(:func:`per_seed`). Two arms are compared by Welch's t-test (statsmodels)
and a percentile-bootstrap 95 % interval of the difference of their means
(``scipy.stats.bootstrap``, :func:`compare`); a share of successful seeds
gets a Wilson 95 % interval (statsmodels, :func:`success_rate`); and
:func:`decide` turns a comparison's two tests into one of the
:data:`VERDICTS`. :mod:`surprise_lib.analysis.verdicts` applies them to the paper's
claims; :mod:`surprise_lib.experiments.sequential` to the pre-registered stages.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import pandas as pd

__all__ = [
    "KEYS",
    "RULES",
    "VERDICTS",
    "Comparison",
    "compare",
    "decide",
    "mean_half_width",
    "per_seed",
    "success_rate",
    "tost",
    "welch",
    "wilson_interval",
]

KEYS = ["experiment", "method", "variant", "seed"]


def per_seed(table: pd.DataFrame, column: str, last: int = 20) -> pd.Series:
    """Mean of ``column`` over each run's last ``last`` epochs, indexed by
    experiment, method, variant and seed (epochs with NaN are skipped)."""
    if column not in table:
        raise ValueError(f"no column {column!r}; the table has {', '.join(table.columns)}")
    final = table.groupby(KEYS)["epoch"].transform("max")
    tail = table[table.epoch > final - last]
    return tail.groupby(KEYS)[column].mean()


def wilson_interval(successes: int, n: int, alpha: float = 0.05) -> tuple[float, float]:
    """Wilson score interval of a proportion (95 % by default), from statsmodels."""
    from statsmodels.stats.proportion import proportion_confint

    if n == 0:
        return float("nan"), float("nan")
    low, high = proportion_confint(successes, n, alpha=alpha, method="wilson")
    return max(0.0, float(low)), min(1.0, float(high))


def mean_half_width(std, n, level: float = 0.95):
    """Half the width of the t interval of a mean, ``t_level(n - 1) * std / sqrt(n)``,
    for numbers or arrays of sample standard deviations ``std`` and counts ``n``;
    NaN where ``n < 2``."""
    from scipy.stats import t as t_dist

    n = np.asarray(n, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        df = np.where(n > 1, n - 1, np.nan)
        return t_dist.ppf(0.5 + level / 2, df) * np.asarray(std, dtype=float) / np.sqrt(n)


def success_rate(values: pd.Series, threshold: float = 0.0) -> dict[str, float]:
    """Share of seeds whose value exceeds ``threshold`` (e.g. a mean return over
    the last 20 epochs above 0: the goal was earned), with its Wilson interval."""
    values = values.dropna()
    k, n = int((values > threshold).sum()), len(values)
    low, high = wilson_interval(k, n)
    return {"successes": k, "seeds": n, "rate": k / n if n else float("nan"),
            "low": low, "high": high}  # fmt: skip


#: The words a verdict can take. For a claim of a difference in a stated
#: direction ("a > b"): ``reproduced`` when Welch's test finds the difference
#: at the level alpha with the claimed sign; ``contradicted`` when it finds it
#: with the opposite sign; ``equivalent`` when it finds none and the TOST
#: equivalence test shows the difference inside the claim's margin (an effect
#: as large as the margin is ruled out, which goes against the claim);
#: ``inconclusive`` when none of these holds. For a claim of sameness ("a = b"): ``equivalent``
#: when TOST shows the difference inside the margin (the claim holds);
#: ``contradicted`` when Welch's test finds a difference and TOST does not
#: place it inside the margin; ``inconclusive`` otherwise. "No difference
#: found" is never read as "the same".
VERDICTS = ("reproduced", "contradicted", "equivalent", "inconclusive")


#: The two decision rules a plan can be read under. ``amended`` is the rule of
#: commit d2cc24e (2026-12-18 06:41 UTC, before any look), which the claims
#: table applies: every test has a margin and can end *equivalent*, and TOST
#: runs at the look's two-sided level. ``registered`` is the rule the first
#: plans were registered under (commit 5edce70, 06:08 UTC): a difference test
#: ends only when Welch's test crosses, and a sameness test is *contradicted*
#: once Welch's test crosses, else *equivalent* once TOST passes at the
#: one-sided level ``alpha / 2``. ``plans/README.md`` tells the story.
RULES = ("amended", "registered")


def decide(
    direction: int,
    difference: float,
    p_difference: float,
    p_equivalence: float,
    alpha: float,
    rule: str = "amended",
) -> str:
    """The verdict of one comparison, from its two tests at the level ``alpha``.

    ``direction`` is the claimed sign of ``difference`` (arm a minus arm b):
    +1 or -1 for a claimed difference, 0 for a claimed sameness.
    ``p_difference`` is the two-sided p-value of the test of no difference,
    ``p_equivalence`` that of the equivalence test (NaN when there is none).
    ``alpha`` is the level of this look: 0.05 for a fixed-sample test, or the
    boundary of a group-sequential plan at one interim look. See
    :data:`VERDICTS` for the rules. ``rule`` is one of :data:`RULES`.
    """
    if direction not in (-1, 0, 1):
        raise ValueError(f"direction must be -1, 0 or +1, got {direction!r}")
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1), got {alpha!r}")
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
    if rule == "registered":
        if p_difference < alpha:
            if direction == 0:
                return "contradicted"
            return "reproduced" if np.sign(difference) == direction else "contradicted"
        if direction == 0 and p_equivalence < alpha / 2:
            return "equivalent"
        return "inconclusive"
    if direction == 0:
        if p_equivalence < alpha:
            return "equivalent"
        return "contradicted" if p_difference < alpha else "inconclusive"
    if p_difference < alpha:
        return "reproduced" if np.sign(difference) == direction else "contradicted"
    return "equivalent" if p_equivalence < alpha else "inconclusive"


@dataclass(frozen=True)
class Comparison:
    """Arm a against arm b on one statistic per seed."""

    mean_a: float
    std_a: float
    n_a: int
    mean_b: float
    std_b: float
    n_b: int
    difference: float
    low: float
    high: float
    p_value: float

    def verdict(self, expect_positive: bool, alpha: float = 0.05) -> str:
        """ "reproduced" when the difference has the expected sign and is
        significant, "contradicted" when significant the other way, else
        "inconclusive" (:func:`decide` without an equivalence test)."""
        return decide(1 if expect_positive else -1, self.difference, self.p_value, math.nan, alpha)


def _arms(a: pd.Series, b: pd.Series) -> tuple[np.ndarray, np.ndarray]:
    x, y = np.asarray(a.dropna(), float), np.asarray(b.dropna(), float)
    if len(x) < 2 or len(y) < 2:
        raise ValueError(f"each arm needs at least 2 seeds, got {len(x)} and {len(y)}")
    return x, y


def welch(x: np.ndarray, y: np.ndarray, alpha: float = 0.05) -> tuple[float, float, float]:
    """Welch's two-sided p-value and (1 - alpha) interval of mean(x) - mean(y)."""
    from statsmodels.stats.weightstats import CompareMeans, DescrStatsW

    d = float(x.mean() - y.mean())
    if x.var() == 0 and y.var() == 0:  # no spread: the test is undefined
        return (1.0 if d == 0 else 0.0), d, d
    means = CompareMeans(DescrStatsW(x), DescrStatsW(y))
    _, p, _ = means.ttest_ind(usevar="unequal")
    low, high = means.tconfint_diff(alpha=alpha, usevar="unequal")
    return float(p), float(low), float(high)


def tost(x: np.ndarray, y: np.ndarray, margin: float) -> float:
    """p-value of TOST (two one-sided Welch tests) for |mean(x) - mean(y)| < margin."""
    from statsmodels.stats.weightstats import ttost_ind

    if x.var() == 0 and y.var() == 0:
        return 0.0 if abs(x.mean() - y.mean()) < margin else 1.0
    p, _, _ = ttost_ind(x, y, -margin, margin, usevar="unequal")
    return float(p)


def compare(a: pd.Series, b: pd.Series, *, resamples: int = 10_000, seed: int = 0) -> Comparison:
    """Welch's t-test of mean(a) = mean(b) (statsmodels) and a percentile-
    bootstrap 95 % interval of mean(a) - mean(b), each arm resampled on its
    own (``scipy.stats.bootstrap``)."""
    from scipy import stats

    x, y = _arms(a, b)
    p, _, _ = welch(x, y)
    with warnings.catch_warnings():
        # An arm without spread (every seed at the goal) is common; scipy then
        # warns that the bootstrap distribution is degenerate.
        warnings.simplefilter("ignore", RuntimeWarning)
        warnings.simplefilter("ignore", getattr(stats, "DegenerateDataWarning", RuntimeWarning))
        boot = stats.bootstrap(
            (x, y), lambda u, v, axis: u.mean(axis) - v.mean(axis), n_resamples=resamples,
            paired=False, vectorized=True, method="percentile", rng=np.random.default_rng(seed),
        )  # fmt: skip
    low, high = boot.confidence_interval
    return Comparison(
        float(x.mean()), float(x.std(ddof=1)), len(x),
        float(y.mean()), float(y.std(ddof=1)), len(y),
        float(x.mean() - y.mean()), float(low), float(high), p,
    )  # fmt: skip


# --- The claims -----------------------------------------------------------
