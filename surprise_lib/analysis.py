"""Reading the runs: per-seed statistics, success rates, comparisons, the claims.

The paper's claims are judged on one number per seed, the mean of a column
over the last epochs of a run (:func:`per_seed`). Two arms are compared by
Welch's t-test (statsmodels) and a percentile-bootstrap 95 % interval of the
difference of their means (``scipy.stats.bootstrap``, :func:`compare`); a
share of successful seeds gets a Wilson 95 % interval (statsmodels,
:func:`success_rate`). :data:`CLAIMS` lists every comparison the book tests,
with its arms, statistic, expected direction and equivalence margin, and
:func:`claims` judges them all over a results folder in one table: the one
source of every verdict the book prints. :func:`replay` runs a saved
Teacher-policy snapshot again, for pictures of what the Teacher demonstrated.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

__all__ = [
    "CLAIMS",
    "FIGURES",
    "MARGINS",
    "VERDICTS",
    "Claim",
    "Comparison",
    "Margin",
    "claims",
    "code_versions",
    "compare",
    "decide",
    "describe",
    "per_seed",
    "replay",
    "success_rate",
    "verdict_table",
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


def decide(
    direction: int, difference: float, p_difference: float, p_equivalence: float, alpha: float
) -> str:
    """The verdict of one comparison, from its two tests at the level ``alpha``.

    ``direction`` is the claimed sign of ``difference`` (arm a minus arm b):
    +1 or -1 for a claimed difference, 0 for a claimed sameness.
    ``p_difference`` is the two-sided p-value of the test of no difference,
    ``p_equivalence`` that of the equivalence test (NaN when there is none).
    ``alpha`` is the level of this look: 0.05 for a fixed-sample test, or the
    boundary of a group-sequential plan at one interim look. See
    :data:`VERDICTS` for the rules.
    """
    if direction not in (-1, 0, 1):
        raise ValueError(f"direction must be -1, 0 or +1, got {direction!r}")
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1), got {alpha!r}")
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


def _welch(x: np.ndarray, y: np.ndarray, alpha: float = 0.05) -> tuple[float, float, float]:
    """Welch's two-sided p-value and (1 - alpha) interval of mean(x) - mean(y)."""
    from statsmodels.stats.weightstats import CompareMeans, DescrStatsW

    d = float(x.mean() - y.mean())
    if x.var() == 0 and y.var() == 0:  # no spread: the test is undefined
        return (1.0 if d == 0 else 0.0), d, d
    means = CompareMeans(DescrStatsW(x), DescrStatsW(y))
    _, p, _ = means.ttest_ind(usevar="unequal")
    low, high = means.tconfint_diff(alpha=alpha, usevar="unequal")
    return float(p), float(low), float(high)


def _tost(x: np.ndarray, y: np.ndarray, margin: float) -> float:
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
    p, _, _ = _welch(x, y)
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


@dataclass(frozen=True)
class Margin:
    """An equivalence margin: the largest difference that counts as "the same"."""

    value: float
    reason: str


#: Equivalence margins, fixed before the sequential sweeps: 10 % of the range
#: the statistic can take on the task.
MARGINS = {
    "mountaincar": Margin(10.0, "10 % of MountainCar's return range, 0 to 100 (100 for the flag)"),
    "cartpole": Margin(50.0, "10 % of the cart-pole's return range, 0 to 500 (1 per upright step)"),
    "halfcheetah": Margin(
        50.0,
        "10 % of HalfCheetah's return range, 0 to 500 (1 per step beyond 5 m, 500 steps); "
        "the top is out of reach, since the torso needs steps to get 5 m out, but it is the "
        "range the reward allows, stated before any run, as for the cart-pole",
    ),
    "force": Margin(0.1, "10 % of the mean |force| range, 0 to 1 (actions clipped to [-1, 1])"),
}


@dataclass(frozen=True)
class Claim:
    """One comparison the book tests: arm a against arm b on one statistic.

    Arms are ``"method"`` or ``"method/variant"`` (variant ``default`` when
    left out), as in the results folder. ``direction`` is the sign the paper
    gives to mean(a) - mean(b): +1 or -1 for a claimed difference, 0 for a
    claimed sameness, which is judged by TOST with ``margin``.
    """

    claim: str
    task: str
    who: str
    arm_a: str
    arm_b: str
    statistic: str
    direction: int
    margin: Margin
    chapter: str
    figure: str
    paper: str

    @property
    def section(self) -> str:
        """The heading anchor of the chapter section that tests the claim."""
        return SECTIONS[self.claim]

    def arm(self, which: str) -> tuple[str, str]:
        method, _, variant = getattr(self, f"arm_{which}").partition("/")
        return method, variant or "default"


#: Where each claim is tested: the anchor of its section in its chapter.
SECTIONS = {
    "C1 pair = surprise": "the-teacher-student-pair-against-surprise-maximisation",
    "C1 baselines fail": "learners-without-a-drive-to-explore",
    "C2 Students alike": "testing-c2",
    "C2 Student gains": "testing-c2",
    "C2 Teachers alike": "testing-c2",
    "C3 larger forces": "testing-c3",
    "C4 heavier weight": "figure-4-a-heavier-student-weight-on-halfcheetah",
}


def _c1() -> list[Claim]:
    rows = []
    tasks = {"mountaincar": "mountaincar", "cartpole": "cartpole", "halfcheetah": "halfcheetah"}
    for task, margin in tasks.items():
        rows.append(Claim(
            "C1 pair = surprise", task, "teacher", "ours", "surprise", "teacher_return", 0,
            MARGINS[margin], "08_identical_agents", "Fig. 1",
            "with identical agents the balancing Teacher learns as well as surprise maximisation",
        ))  # fmt: skip
        rows.append(Claim(
            "C1 pair = surprise", task, "student", "ours", "surprise", "student_return", 0,
            MARGINS[margin], "08_identical_agents", "Fig. 1",
            "and so does its Student, against the surprise maximiser's Student",
        ))  # fmt: skip
    for task, margin in tasks.items():
        for a in ("ours", "surprise"):
            for b in ("trpo", "ppo"):
                rows.append(Claim(
                    "C1 baselines fail", task, "teacher", a, b, "teacher_return", 1,
                    MARGINS[margin], "08_identical_agents", "Fig. 1",
                    "TRPO and PPO without a surprise bonus earn low returns",
                ))  # fmt: skip
    rows.append(Claim(
        "C1 baselines fail", "halfcheetah", "teacher", "surprise/vime-reward",
        "trpo/vime-reward", "teacher_return", 1, MARGINS["halfcheetah"],
        "08_identical_agents", "Fig. 1", "the same on VIME's sparser HalfCheetah reward",
    ))  # fmt: skip
    return rows


def _c2_to_c4() -> list[Claim]:
    pairs = {
        "mountaincar-power": "mountaincar",
        "cartpole-xlimit": "cartpole",
        "cartpole-polemass": "cartpole",
        "halfcheetah-headangle": "halfcheetah",
    }
    rows = []
    for task, margin in pairs.items():
        # The paper's text excepts MountainCar from the Students' gain.
        gain = 0 if task == "mountaincar-power" else 1
        rows.append(Claim(
            "C2 Student gains" if gain else "C2 Students alike", task, "student", "ours",
            "surprise", "student_return", gain, MARGINS[margin],
            "09_heterogeneous_students", "Fig. 2",
            "the balancing Teacher's Student earns more" if gain
            else "no gain for the Student on MountainCar (the one exception the text makes)",
        ))  # fmt: skip
    for task, margin in pairs.items():
        rows.append(Claim(
            "C2 Teachers alike", task, "teacher", "ours", "surprise", "teacher_return", 0,
            MARGINS[margin], "09_heterogeneous_students", "Fig. 2",
            "the two Teachers' returns differ little",
        ))  # fmt: skip
    rows.append(Claim(
        "C3 larger forces", "mountaincar-power", "teacher", "ours", "surprise",
        "teacher_mean_abs_action", 1, MARGINS["force"], "10_what_the_teacher_shows", "Fig. 3",
        "the balancing Teacher demonstrates larger forces to the weaker Student",
    ))  # fmt: skip
    rows.append(Claim(
        "C4 heavier weight", "halfcheetah-headangle", "student", "ours/eta0_student=0.005",
        "ours", "student_return", 1, MARGINS["halfcheetah"], "11_weighing_surprises", "Fig. 4",
        # The surprise maximiser ignores eta0_S, so both weights share one rival
        # arm and the widening of the gap is exactly this difference.
        "a larger eta0_S (0.005 against 0.001) widens the Student's lead over the "
        "surprise maximiser's",
    ))  # fmt: skip
    return rows


#: Every comparison the book tests, in the order of the verdict table. The
#: sequential sweep plans read their arms, statistics, directions and margins
#: from here; extend it by appending :class:`Claim` rows.
CLAIMS: tuple[Claim, ...] = tuple(_c1() + _c2_to_c4())


def _t_power(effect: float, n_a: float, alpha: float, ratio: float, alternative: str) -> float:
    """TTestIndPower's power; statsmodels returns NaN where the power is 1 to
    within rounding (very large effects), which we return as 1."""
    from statsmodels.stats.power import TTestIndPower

    value = float(TTestIndPower().power(effect, n_a, alpha, ratio=ratio, alternative=alternative))
    return 1.0 if math.isnan(value) and effect > 0 else value


def _power(
    delta: float, spread: float, margin: float, n_a: int, n_b: int, alpha: float, direction: int
) -> float:
    """Power at a true difference ``delta`` with a common standard deviation
    ``spread``: of the two-sided test for a claimed difference, or (a lower
    bound, p1 + p2 - 1) of TOST for a claimed sameness."""
    if not spread > 0 or not math.isfinite(delta):
        return math.nan
    ratio = n_b / n_a
    if direction != 0:
        if delta == 0:
            return math.nan
        return _t_power(abs(delta) / spread, n_a, alpha, ratio, "two-sided")
    sides = [_t_power((margin - s * delta) / spread, n_a, alpha, ratio, "larger") for s in (1, -1)]
    return max(0.0, sides[0] + sides[1] - 1)


def _seeds_for(
    target: float, delta: float, spread: float, margin: float, alpha: float, direction: int
) -> float:
    """Seeds per arm (equal arms) for power ``target`` at ``delta`` and ``spread``:
    the smallest n >= 2 whose power reaches it (power grows with n)."""
    if not spread > 0 or not math.isfinite(delta) or (direction != 0 and delta == 0):
        return math.nan
    if direction == 0 and abs(delta) >= margin:
        return math.inf  # no number of seeds shows sameness at this true difference

    def enough(n: int) -> bool:
        return _power(delta, spread, margin, n, n, alpha, direction) >= target

    high = 2
    while not enough(high):
        high *= 2
    low = high // 2  # not enough (or 1, below the smallest arm)
    while high - low > 1:
        mid = (low + high) // 2
        low, high = (low, mid) if enough(mid) else (mid, high)
    return float(max(2, high))


def _judge(claim: Claim, x: np.ndarray, y: np.ndarray, alpha: float, target: float) -> dict:
    n_a, n_b = len(x), len(y)
    row = {"n_a": n_a, "n_b": n_b}
    nan = math.nan
    if n_a < 2 or n_b < 2:  # not testable yet
        row.update({k: nan for k in ("mean_a", "sd_a", "mean_b", "sd_b", "difference", "ci_low",
                                     "ci_high", "p_value", "p_welch", "p_tost", "power",
                                     "seeds_for_80")})  # fmt: skip
        return {**row, "verdict": "inconclusive"}
    p_welch, low, high = _welch(x, y, alpha)
    p_tost = _tost(x, y, claim.margin.value)
    difference = float(x.mean() - y.mean())
    spread = math.sqrt((x.var(ddof=1) + y.var(ddof=1)) / 2)
    m = claim.margin.value
    return {
        **row,
        "mean_a": float(x.mean()), "sd_a": float(x.std(ddof=1)),
        "mean_b": float(y.mean()), "sd_b": float(y.std(ddof=1)),
        "difference": difference, "ci_low": low, "ci_high": high,
        "p_value": p_tost if claim.direction == 0 else p_welch,
        "p_welch": p_welch, "p_tost": p_tost,
        "power": _power(difference, spread, m, n_a, n_b, alpha, claim.direction),
        "seeds_for_80": _seeds_for(target, difference, spread, m, alpha, claim.direction),
        "verdict": decide(claim.direction, difference, p_welch, p_tost, alpha),
    }  # fmt: skip


def claims(
    results_dir: str | Path,
    *,
    claim: str | None = None,
    alpha: float = 0.05,
    last: int = 20,
    power: float = 0.8,
    table: pd.DataFrame | None = None,
) -> pd.DataFrame:
    """The verdict table: one row per comparison of :data:`CLAIMS`, judged
    over the runs in ``results_dir``.

    Each arm gives one number per seed, the mean of the claim's statistic over
    the run's last ``last`` epochs (:func:`per_seed`). Columns: ``claim``
    (C1 to C4 and a sub-label), ``task``, ``who`` (teacher or student),
    ``arm_a``, ``arm_b``, ``n_a``, ``n_b``, ``mean_a``, ``sd_a``, ``mean_b``,
    ``sd_b``, ``difference`` (mean a - mean b) with its Welch ``ci_low`` and
    ``ci_high`` at level 1 - ``alpha``, ``p_value`` of the row's ``test``
    (Welch's t for a claimed difference, TOST at ``margin`` for a claimed
    sameness), ``verdict`` (one of :data:`VERDICTS`), then ``expected``,
    ``margin``, ``p_welch``, ``p_tost``, ``power`` (reached at the observed
    difference and spread: TTestIndPower for the two-sided test, a lower
    bound for TOST), ``seeds_for_80`` (seeds per arm for ``power`` at the
    observed difference and spread; inf when no number of seeds can show
    sameness), ``chapter``, ``section`` (its heading anchor), ``figure``,
    ``statistic`` and ``paper`` (the
    claim in words). ``claim`` keeps the rows whose label starts with it
    ("C2", "C2 Teachers alike"); ``table`` reuses a table from
    :func:`surprise_lib.results.load` of the same folder.
    """
    from surprise_lib import results

    chosen = [c for c in CLAIMS if claim is None or c.claim.startswith(claim)]
    if not chosen:
        labels = ", ".join(dict.fromkeys(c.claim for c in CLAIMS))
        raise ValueError(f"unknown claim {claim!r}; the claims are {labels}")
    if not 0 < power < 1:
        raise ValueError(f"power must be in (0, 1), got {power!r}")
    if table is None:
        table = results.load(results_dir)
    rows = []
    for c in chosen:
        arms = []
        for which in ("a", "b"):
            method, variant = c.arm(which)
            runs = table[(table.experiment == c.task) & (table.method == method)
                         & (table.variant == variant)]  # fmt: skip
            arms.append(per_seed(runs, c.statistic, last).to_numpy(float) if len(runs)
                        else np.empty(0))  # fmt: skip
        x, y = (v[~np.isnan(v)] for v in arms)
        m = c.margin.value
        row = {"claim": c.claim, "task": c.task, "who": c.who, "arm_a": c.arm_a,
               "arm_b": c.arm_b, **_judge(c, x, y, alpha, power)}  # fmt: skip
        row["test"] = f"TOST ±{m:g}" if c.direction == 0 else "Welch t"
        row["expected"] = {1: "a > b", -1: "a < b", 0: f"|a - b| < {m:g}"}[c.direction]
        row.update(margin=m, chapter=c.chapter, section=c.section, figure=c.figure,
                   statistic=c.statistic, paper=c.paper)  # fmt: skip
        rows.append(row)
    order = ["claim", "task", "who", "arm_a", "arm_b", "n_a", "n_b", "mean_a", "sd_a",
             "mean_b", "sd_b", "difference", "ci_low", "ci_high", "p_value", "test", "verdict",
             "expected", "margin", "p_welch", "p_tost", "power", "seeds_for_80", "chapter",
             "section", "figure", "statistic", "paper"]  # fmt: skip
    return pd.DataFrame(rows)[order]


def _p(p: float) -> str:
    return "< 0.001" if p < 0.001 else f"{p:.3f}"


def _num(x: float) -> str:
    return f"{x:+.3g}" if abs(x) < 1 else f"{x:+.1f}"


def verdict_table(rows: pd.DataFrame) -> pd.DataFrame:
    """The rows of :func:`claims` as a chapter shows them: one line per
    comparison, means ± standard deviations, the difference with its
    interval, both p-values, the deciding test and the verdict."""

    def spread(mean: pd.Series, sd: pd.Series) -> list[str]:
        return [f"{m:.3g} ± {s:.2g}" if abs(m) < 1 else f"{m:.1f} ± {s:.1f}"
                for m, s in zip(mean, sd, strict=True)]  # fmt: skip

    return pd.DataFrame({
        "claim": rows.claim, "task": rows.task, "who": rows.who,
        "a vs b": rows.arm_a + " vs " + rows.arm_b,
        "seeds": rows.n_a.astype(str) + " / " + rows.n_b.astype(str),
        "a": spread(rows.mean_a, rows.sd_a), "b": spread(rows.mean_b, rows.sd_b),
        "difference [95 % CI]": [f"{_num(d)} [{_num(lo)}, {_num(hi)}]" for d, lo, hi
                                 in zip(rows.difference, rows.ci_low, rows.ci_high, strict=True)],
        "p (Welch)": rows.p_welch.map(_p), "p (TOST)": rows.p_tost.map(_p),
        "test": rows.test, "verdict": rows.verdict,
    }).set_index(["claim", "task", "who"])  # fmt: skip


def describe(rows: pd.DataFrame) -> str:
    """The rows of :func:`claims` in words, one line each, for a chapter to print."""

    def p_is(p: float) -> str:
        return _p(p) if p < 0.001 else f"= {_p(p)}"

    return "\n".join(
        f"{r.claim}, {r.task}, {r.who} ({r.arm_a} vs {r.arm_b}, {r.n_a} and {r.n_b} seeds): "
        f"{r.verdict}; difference {_num(r.difference)} [{_num(r.ci_low)}, {_num(r.ci_high)}], "
        f"Welch p {p_is(r.p_welch)}, TOST p {p_is(r.p_tost)} at ±{r.margin:g}"
        for r in rows.itertuples()
    )


#: The runs each of the paper's figures is drawn from: (experiment, variant).
FIGURES = {
    "Fig. 1": (("mountaincar", "default"), ("cartpole", "default"), ("halfcheetah", "default")),
    "Fig. 2": tuple(
        (pair, "default")
        for pair in (
            "mountaincar-power",
            "cartpole-xlimit",
            "cartpole-polemass",
            "halfcheetah-headangle",
        )
    ),  # fmt: skip
    "Fig. 3": (("mountaincar-power", "default"),),
    "Fig. 4": (
        ("halfcheetah-headangle", "default"),
        ("halfcheetah-headangle", "eta0_student=0.005"),
    ),
}


def code_versions(results_dir: str | Path, *, per: str = "experiment") -> pd.DataFrame:
    """Which code versions and CPUs made each figure's runs, from the manifests.

    One row per figure and experiment (``per="experiment"``) or per figure
    (``per="figure"``): ``runs``, ``commits`` (distinct git commits),
    ``fingerprints`` (distinct fingerprints of the library's source), ``cpus``
    (distinct CPU models), and each commit (12 characters) with its number of
    runs, in the order of the runs' start.
    """
    from surprise_lib import checks, results

    checks.one_of("per", per, ("experiment", "figure"))
    root = Path(results_dir)
    if not root.is_dir():
        raise ValueError(f"{root}: no such results folder")
    manifests = [results.read_manifest(d) for d in results.run_dirs(root)]
    done = pd.DataFrame([m for m in manifests if m["status"] == "done"])
    groups = []
    for figure, members in FIGURES.items():
        parts = [(experiment, variant, done[(done.experiment == experiment)
                                            & (done.variant == variant)])
                 for experiment, variant in members]  # fmt: skip
        if per == "figure":
            parts = [("all", "", pd.concat([runs for _, _, runs in parts]))]
        groups += [(figure, *part) for part in parts]
    rows = []
    for figure, experiment, variant, runs in groups:
        runs = runs.sort_values("started")
        counts = runs.git_commit.str[:12].value_counts(sort=False)
        rows.append({
            "figure": figure, "experiment": experiment, "variant": variant,
            "runs": len(runs), "commits": runs.git_commit.nunique(),
            "fingerprints": runs.code_fingerprint.nunique(), "cpus": runs.cpu.nunique(),
            "commit (runs)": ", ".join(f"{c} ({n})" for c, n in counts.items()),
        })  # fmt: skip
    table = pd.DataFrame(rows)
    return table.drop(columns=["experiment", "variant"]) if per == "figure" else table


def replay(
    run_dir: str | Path,
    epoch: int,
    *,
    episodes: int = 1,
    student: bool = False,
    seed: int = 0,
) -> list[pd.DataFrame]:
    """Run the Teacher-policy snapshot of ``epoch`` saved in ``run_dir`` for
    ``episodes`` episodes in the Teacher's environment (or the Student's),
    sampling its actions; one table per episode with the observation
    columns ``obs0, obs1, ...``, ``action`` (what the environment applied;
    the first component for multi-dimensional actions) and ``reward``."""
    import gymnasium as gym
    import torch

    from surprise_lib import results
    from surprise_lib.policies import make_policy
    from surprise_lib.rollout import action_sampler, env_action

    run_dir = Path(run_dir)
    config = results.read_config(run_dir)
    path = run_dir / "policies" / f"teacher_epoch{epoch}.pt"
    if not path.exists():
        saved = sorted(p.name for p in (run_dir / "policies").glob("*.pt"))
        raise ValueError(f"{path} does not exist; saved snapshots: {saved or 'none'}")
    kwargs = config.student_env_kwargs if student else config.teacher_env_kwargs
    env = gym.make(config.env_id, **kwargs)
    policy = make_policy(env.observation_space, env.action_space, config.teacher.policy_hidden)
    policy.load_state_dict(torch.load(path, weights_only=True))
    draw = action_sampler(policy, np.random.default_rng(seed))
    out = []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        rows, done = [], False
        while not done:
            act = env_action(draw(obs[None].astype(np.float32))[0], env.action_space)
            next_obs, reward, terminated, truncated, _ = env.step(act)
            rows.append([*obs, float(np.ravel(act)[0]), reward])
            obs, done = next_obs, terminated or truncated
        names = [f"obs{i}" for i in range(len(obs))]
        out.append(pd.DataFrame(rows, columns=[*names, "action", "reward"]))
    env.close()
    return out
