"""How firmly does a verdict stand? The claims read again in other reasonable ways.

:func:`surprise_lib.analysis.verdicts.claims` judges each comparison one way: the mean
of a statistic over a run's last 20 epochs, one number per seed, compared by
Welch's t-test (a claimed difference) or TOST (a claimed sameness). Other
choices were as defensible before the runs, so a verdict that a slightly
different reading overturns rests on the choice as much as on the runs.
:func:`sensitivity` reads every row again, on the same seeds, at the same
level and margin and in the same direction, four other ways:

- ``last10``: the mean over the last 10 epochs instead of 20;
- ``median``: the median over the last 20 epochs instead of the mean;
- ``mann_whitney``: rank tests instead of t-tests: the two-sided
  Mann-Whitney U test for a difference, and for sameness the rank TOST (the
  larger p of the one-sided Mann-Whitney tests of x + margin > y and of
  x - margin < y: under a shift of one distribution against the other, the
  shift lies within the margin);
- ``deletions``: the row's own reading with one seed left out, each seed of
  each arm in turn: how many of these single deletions change the verdict.

A row a pre-registered plan reads (column ``stage``, "k of K") is read at that
same look: an undecided test before the last stage reads "continue", as in
:func:`surprise_lib.experiments.sequential.look`, the row's own verdict included, so that
"inconclusive" and "continue" never count as a change. Whether the plan would
have stopped at another stage under another reading is not asked.

:func:`among_found` is the post hoc reading of C3: the Teachers' mean force
among the Teachers that earned some reward, and a rank test over all of them.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from surprise_lib.analysis.paper_claims import CLAIMS, Claim
from surprise_lib.analysis.verdicts import FOUND_REWARD, _arm_values
from surprise_lib.core.stats import KEYS, decide, tost, welch

__all__ = [
    "HOWS",
    "READINGS",
    "AmongFound",
    "among_found",
    "claim_of",
    "seed_values",
    "sensitivity",
]

#: How a run's last epochs become its one number per seed.
HOWS = ("mean", "median")

#: The readings :func:`sensitivity` adds to each row, as its columns.
READINGS = ("last10", "median", "mann_whitney", "deletions", "flips")

#: The columns of a claims row that :func:`sensitivity` needs.
_NEEDED = ("claim", "task", "who", "arm_a", "arm_b", "statistic", "verdict", "margin",
           "level", "stage", "n_a", "n_b")  # fmt: skip
_IDENTITY = ("claim", "task", "who", "arm_a", "arm_b")
NA = "n/a"


def claim_of(row: pd.Series) -> Claim:
    """The :class:`~surprise_lib.analysis.paper_claims.Claim` a row of
    :func:`surprise_lib.analysis.verdicts.claims` judges (by claim, task, who, arms and
    statistic): it holds the claimed direction the row does not."""
    key = tuple(row[k] for k in (*_IDENTITY, "statistic"))
    for c in CLAIMS:
        if (c.claim, c.task, c.who, c.arm_a, c.arm_b, c.statistic) == key:
            return c
    raise ValueError(f"no claim in paper_claims.CLAIMS matches the row {key}")


def _stage(row: pd.Series) -> tuple[int, int] | None:
    """The row's look, (k, K) from "k of K", or None for a row no plan reads."""
    text = str(row["stage"] or "")
    if not text or text == "nan":
        return None
    k, sep, total = text.partition(" of ")
    if not sep or not k.isdigit() or not total.isdigit():
        raise ValueError(f"stage must read 'k of K' or be empty; got {text!r}")
    return int(k), int(total)


def _as_look(verdict: str, stage: tuple[int, int] | None) -> str:
    """``verdict`` as the row's plan reads it at its look: an undecided test
    before the last stage goes on ("continue", as ``sequential._look_at``)."""
    if verdict == "inconclusive" and stage is not None and stage[0] < stage[1]:
        return "continue"
    return verdict


def _arm(table: pd.DataFrame, c: Claim, which: str, last: int, how: str) -> pd.Series:
    """One value per seed of arm ``which``: the ``how`` of the statistic over
    each run's last ``last`` epochs (epochs with NaN skipped), indexed by seed.
    A 0/1 found-the-reward statistic is its value at the last epoch, whatever
    ``last`` and ``how`` say (as in :func:`surprise_lib.analysis.verdicts.claims`)."""
    if how == "mean" or c.statistic == FOUND_REWARD:
        return _arm_values(table, c, which, last)
    method, variant = c.arm(which)
    runs = table[(table.experiment == c.task) & (table.method == method)
                 & (table.variant == variant)]  # fmt: skip
    if not len(runs):
        return pd.Series(dtype=float, index=pd.Index([], name="seed"))
    if c.statistic not in runs:
        raise ValueError(f"no column {c.statistic!r}; the table has {', '.join(runs.columns)}")
    final = runs.groupby(KEYS)["epoch"].transform("max")  # the tail rule of stats.per_seed
    tail = runs[runs.epoch > final - last]
    return tail.groupby("seed")[c.statistic].median()


def seed_values(
    table: pd.DataFrame,
    row: pd.Series,
    *,
    last: int = 20,
    how: str = "mean",
    row_last: int = 20,
) -> tuple[pd.Series, pd.Series]:
    """The per-seed values of arm a and arm b of a row of
    :func:`surprise_lib.analysis.verdicts.claims`, on the seeds the row was judged on,
    each the ``how`` (one of :data:`HOWS`) of the row's statistic over a run's
    last ``last`` epochs; indexed by seed.

    The row's seeds are the first ``n_a`` (``n_b``) seeds with a value under
    the reading the row was judged with (the mean over ``row_last`` epochs,
    the ``last`` given to ``claims``): for a row a plan reads, the seeds of
    its stage and no later ones. A seed without a value under this reading
    (every epoch of its tail NaN) is left out. ``table`` is the long table of
    :func:`surprise_lib.experiments.results.load` that the row was judged over."""
    if how not in HOWS:
        raise ValueError(f"how must be one of {HOWS}; got {how!r}")
    for name, value in (("last", last), ("row_last", row_last)):
        if not (isinstance(value, int | np.integer) and value >= 1):
            raise ValueError(f"{name} must be a whole number of epochs >= 1; got {value!r}")
    c = claim_of(row)
    out = []
    for which in ("a", "b"):
        n = int(row[f"n_{which}"])
        judged = _arm_values(table, c, which, row_last).dropna().sort_index()
        if len(judged) < n:
            raise ValueError(
                f"{c.claim}, {c.task}, arm {which}: the row was judged on {n} seeds but the "
                f"table holds {len(judged)}; is it the table the row was judged over?"
            )
        seeds = judged.index[:n]
        out.append(_arm(table, c, which, last, how).reindex(seeds).dropna())
    return out[0], out[1]


def _rank_tests(x: np.ndarray, y: np.ndarray, margin: float) -> tuple[float, float, float]:
    """Mann-Whitney's two-sided p, the rank TOST p (the shift-model TOST: the
    larger one-sided p of x + margin > y and of x - margin < y), and a signed
    number whose sign is the direction of the difference the U test sees
    (U of x minus its mean under no difference, n_x n_y / 2)."""
    from scipy.stats import mannwhitneyu

    test = mannwhitneyu(x, y, alternative="two-sided")
    above = mannwhitneyu(x + margin, y, alternative="greater").pvalue
    below = mannwhitneyu(x - margin, y, alternative="less").pvalue
    shift = float(test.statistic) - len(x) * len(y) / 2
    return float(test.pvalue), float(max(above, below)), shift


def _verdict(direction: int, x: np.ndarray, y: np.ndarray, margin: float, level: float,
             ranks: bool = False) -> str:  # fmt: skip
    """The verdict of ``x`` against ``y`` by :func:`surprise_lib.core.stats.decide`:
    Welch's test and TOST, or (``ranks``) their rank counterparts. Fewer than
    2 seeds in an arm is "inconclusive", as in ``analysis.claims``."""
    if len(x) < 2 or len(y) < 2:
        return "inconclusive"
    if ranks:
        p_difference, p_equivalence, difference = _rank_tests(x, y, margin)
    else:
        p_difference, _, _ = welch(x, y, level)
        p_equivalence = tost(x, y, margin)
        difference = float(x.mean() - y.mean())
    return decide(direction, difference, p_difference, p_equivalence, level)


def _deletions(direction: int, x: np.ndarray, y: np.ndarray, margin: float, level: float,
               stage: tuple[int, int] | None, verdict: str) -> int:  # fmt: skip
    """How many single-seed deletions (one seed out of one arm, each in turn)
    change ``verdict``."""
    changed = 0
    for i in range(len(x)):
        v = _verdict(direction, np.delete(x, i), y, margin, level)
        changed += _as_look(v, stage) != verdict
    for j in range(len(y)):
        v = _verdict(direction, x, np.delete(y, j), margin, level)
        changed += _as_look(v, stage) != verdict
    return changed


def _row_readings(table: pd.DataFrame, row: pd.Series, deletions: bool, row_last: int) -> dict:
    stage = _stage(row)
    out: dict = {k: row[k] for k in _IDENTITY}
    out["verdict"] = _as_look(str(row["verdict"]), stage)
    blank = {"last10": NA, "median": NA, "mann_whitney": NA, "deletions": NA, "flips": pd.NA}
    judged = stage is None or stage[0] > 0  # before a plan's first look nothing is judged
    if row["statistic"] == FOUND_REWARD or not judged or min(row["n_a"], row["n_b"]) < 2:
        return {**out, **blank}
    c = claim_of(row)
    margin, level = float(row["margin"]), float(row["level"])

    def read(last: int, how: str, ranks: bool = False) -> tuple[str, np.ndarray, np.ndarray]:
        a, b = seed_values(table, row, last=last, how=how, row_last=row_last)
        x, y = a.to_numpy(float), b.to_numpy(float)
        return _as_look(_verdict(c.direction, x, y, margin, level, ranks), stage), x, y

    own, x, y = read(row_last, "mean")
    if own != out["verdict"]:
        raise ValueError(
            f"{c.claim}, {c.task}, {c.who} ({c.arm_a} against {c.arm_b}): the table gives "
            f"{own!r} where the row says {row['verdict']!r}; is it the table the row was "
            f"judged over, with last={row_last} and claims' default rule='amended'?"
        )
    out["last10"] = read(10, "mean")[0]
    out["median"] = read(row_last, "median")[0]
    out["mann_whitney"] = read(row_last, "mean", ranks=True)[0]
    if deletions:
        k = _deletions(c.direction, x, y, margin, level, stage, own)
        out.update(deletions=f"{k} of {len(x) + len(y)}", flips=k)
    else:
        out.update(deletions=NA, flips=pd.NA)
    return out


def sensitivity(
    rows: pd.DataFrame,
    table: pd.DataFrame,
    *,
    deletions: bool = True,
    row_last: int = 20,
) -> pd.DataFrame:
    """Each row of :func:`surprise_lib.analysis.verdicts.claims` (``rows``) read again
    over ``table`` (the long table the rows were judged over) in the other
    ways the module describes, with everything else of the row kept: its
    seeds (:func:`seed_values`), level, margin and claimed direction.

    One row per input row: ``claim``, ``task``, ``who``, ``arm_a``, ``arm_b``,
    ``verdict`` (the row's, "continue" for an undecided test before its plan's
    last stage), ``last10``, ``median``, ``mann_whitney`` (the verdicts of
    those readings), ``deletions`` ("k of N": k of the N single-seed deletions
    change the verdict) and ``flips`` (k). A row judged on a share of seeds
    (Fisher's exact test), with an arm of fewer than 2 seeds, or before its
    plan's first look reads "n/a" (``flips`` NA). ``deletions=False`` skips
    the deletions (the slow part: two tests per seed). ``row_last`` is the
    ``last`` the rows were judged with.

    Verdicts follow :func:`surprise_lib.core.stats.decide` under its default rule,
    the ``amended`` one :func:`surprise_lib.analysis.verdicts.claims` reads plans with
    by default. Raises ValueError when ``table`` does not give a row its own
    verdict back: then it is not the table the rows were judged over, or the
    rows were judged another way (another ``last``, the first registered rule).
    """
    missing = [k for k in _NEEDED if k not in rows]
    if missing:
        raise ValueError(
            f"rows lack the column(s) {missing}; pass the table analysis.claims returns"
        )
    found = [_row_readings(table, row, deletions, row_last) for _, row in rows.iterrows()]
    columns = [*_IDENTITY, "verdict", *READINGS]
    out = pd.DataFrame(found, columns=columns, index=rows.index)
    out["flips"] = out["flips"].astype("Int64")
    return out


@dataclass(frozen=True)
class AmongFound:
    """The post hoc reading of C3 (:func:`among_found`)."""

    n_a: int  # seeds of arm a (the row's)
    n_b: int
    earned_within: int | None  # the epochs searched for reward: None for the whole run
    never_a: int  # Teachers of arm a that never earned any reward
    never_b: int
    mean_a: float  # the statistic's mean among arm a's Teachers that earned reward
    mean_b: float
    difference: float  # mean_a - mean_b, among those that earned reward
    p_welch: float  # Welch's two-sided p among those that earned (NaN under 2 seeds)
    p_mann_whitney: float  # two-sided Mann-Whitney p over all the row's seeds


def _one_row(rows: pd.DataFrame | pd.Series, claim: str) -> pd.Series:
    """The row of claim ``claim`` in a claims table, or ``rows`` if it is a row."""
    if isinstance(rows, pd.Series):
        return rows
    if not isinstance(rows, pd.DataFrame):
        raise TypeError(f"rows must be a claims table or one of its rows; got {type(rows)}")
    chosen = rows[rows["claim"] == claim]
    if len(chosen) != 1:
        labels = ", ".join(dict.fromkeys(rows["claim"]))
        raise ValueError(
            f"rows must hold exactly one row of claim {claim!r}, found {len(chosen)}; "
            f"the claims there are {labels}"
        )
    return chosen.iloc[0]


def among_found(
    table: pd.DataFrame,
    rows: pd.DataFrame | pd.Series,
    *,
    claim: str = "C3 larger forces",
    earned_within: int | None = None,
    row_last: int = 20,
) -> AmongFound:
    """C3 read again once its verdict is known (post hoc, so a second look, not
    a test of the claim): a Teacher that never earns any reward keeps pushing
    as it started, so a share of such Teachers moves an arm's mean force. Count
    them in each arm (a Teacher found the reward when one of its episodes
    earned any, the definition of ``analysis.FOUND_REWARD``), compare the
    statistic's means among the others (Welch), and compare all seeds by the
    Mann-Whitney U test (two-sided), which one group of outlying seeds moves
    less than it moves a mean.

    ``earned_within`` = k searches only a run's last k epochs for reward (its
    Teacher earned nothing in the epochs the statistic averages, for k = 20):
    a Teacher that found the flag once early and lost it counts as one that
    earned nothing. None (the default) searches the whole run.

    ``rows`` is the table of :func:`surprise_lib.analysis.verdicts.claims` (its one row
    whose ``claim`` is ``claim`` is read) or that row itself; the seeds are the
    row's (:func:`seed_values`), ``table`` the long table it was judged over.
    """
    row = _one_row(rows, claim)
    c = claim_of(row)
    if c.statistic == FOUND_REWARD:
        raise ValueError(f"{c.claim}: its statistic is {FOUND_REWARD!r} already")
    if earned_within is not None and not (
        isinstance(earned_within, int | np.integer) and earned_within >= 1
    ):
        raise ValueError(f"earned_within must be None or epochs >= 1; got {earned_within!r}")
    values = seed_values(table, row, row_last=row_last)
    if earned_within is None:  # 1 for a Teacher that ever earned reward
        found, last = dataclasses.replace(c, statistic=FOUND_REWARD), 1
    else:  # the mean success rate over the last epochs: > 0 when any earned
        found, last = dataclasses.replace(c, statistic="teacher_success_rate"), earned_within
    earned = [
        _arm_values(table, found, which, last).reindex(v.index).fillna(0) > 0
        for which, v in zip("ab", values, strict=True)
    ]
    x, y = (v[e].to_numpy(float) for v, e in zip(values, earned, strict=True))
    p = welch(x, y)[0] if len(x) >= 2 and len(y) >= 2 else math.nan
    from scipy.stats import mannwhitneyu

    everyone = mannwhitneyu(values[0].to_numpy(float), values[1].to_numpy(float))
    nan = math.nan
    return AmongFound(
        n_a=len(values[0]), n_b=len(values[1]), earned_within=earned_within,
        never_a=int((~earned[0]).sum()), never_b=int((~earned[1]).sum()),
        mean_a=float(x.mean()) if len(x) else nan, mean_b=float(y.mean()) if len(y) else nan,
        difference=float(x.mean() - y.mean()) if len(x) and len(y) else nan,
        p_welch=float(p), p_mann_whitney=float(everyone.pvalue),
    )  # fmt: skip
