"""Pre-registered sequential sweeps: stages of seeds, and when to stop.

A claim that ten seeds per arm cannot decide gets a *plan*, committed before
its runs: a sweep file (the runs of every stage) with a ``[plan]`` table (the
stopping rule). Seeds are added in stages of ``stage_size`` per arm, up to
``max_seeds``; after each stage the comparison is looked at, and the sweep
stops as soon as it crosses a group-sequential boundary. The boundaries
spend the overall two-sided 5 % of a false difference over the looks with
the O'Brien–Fleming-type spending function of Lan and DeMets,

    alpha_side(t) = 2 - 2 Phi(z_{1 - alpha/4} / sqrt(t))      (each side),

where ``t`` is the share of the maximum seeds seen so far, so early looks
need overwhelming evidence and the last look needs little more than a fixed
5 % test. :func:`boundaries` computes them by the recursive numerical
integration of Armitage, McPherson and Rowe (the classical method behind
group-sequential software), exactly enough to reproduce the published
values (4.877, 3.357, 2.680, 2.290, 2.031 for five equal looks).

Stage ``k`` uses the seeds ``0 .. k * stage_size - 1`` (only complete stages
count, so a half-finished stage changes nothing). Each test of a plan
compares one statistic per seed (:func:`surprise_lib.core.stats.per_seed`) between
two arms with Welch's t-test and the TOST equivalence test at the test's
``margin``, both at the look's nominal level (its boundary as a p-value), and
:func:`surprise_lib.core.stats.decide` gives the verdict: a claimed difference is
*reproduced* or *contradicted* once Welch's test crosses, a claimed sameness
(``kind = "equivalence"``) is *equivalent* once TOST passes, and a test still
undecided at the last stage is *inconclusive*.

A plan's sweep stops when its ``primary`` test is decided, or at
``max_seeds``; its other tests are read at the same looks. Seeds run past
the stage that decided it (ahead of the look, or by hand) change nothing:
the plan is read at its first deciding look (:func:`stopping_stage`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from scipy.optimize import brentq
from scipy.stats import norm

from surprise_lib.core import checks
from surprise_lib.core.stats import RULES, decide, per_seed, tost, welch

__all__ = [
    "FIRST_RULE_PLANS",
    "Plan",
    "PlanTest",
    "Standing",
    "boundaries",
    "last_look",
    "level",
    "look",
    "missing_seeds",
    "plan_from_dict",
    "seed_ranges",
    "stage_seeds",
    "standing",
    "stopping_stage",
]

KINDS = ("difference", "equivalence")

#: The plans registered (commit 5edce70) before the rule was amended (commit
#: d2cc24e): only these can be read under :data:`surprise_lib.core.stats.RULES`'
#: ``registered`` rule. The plans added later were registered under the
#: amended rule, which is then their rule as registered too.
FIRST_RULE_PLANS = frozenset({
    "plan-cartpole-polemass", "plan-halfcheetah-eta", "plan-halfcheetah-headangle",
    "plan-mountaincar", "plan-mountaincar-power",
})  # fmt: skip
DIRECTIONS = ("greater", "less")


def boundaries(fractions, alpha: float = 0.05, points: int = 2001) -> np.ndarray:
    """Two-sided z boundaries at the looks ``fractions`` (increasing, in (0, 1]).

    Each side spends ``alpha / 2`` with the O'Brien–Fleming-type function
    ``2 - 2 Phi(z_{1-alpha/4} / sqrt(t))``; the probability of crossing
    either boundary at some look, when there is no difference, is ``alpha``
    at ``t = 1``. ``points`` is the integration grid per look.
    """
    t = np.asarray(fractions, dtype=float)
    if t.ndim != 1 or len(t) == 0 or np.any(np.diff(t) <= 0) or t[0] <= 0 or t[-1] > 1:
        raise ValueError(f"fractions must increase within (0, 1]; got {list(t)}")
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must lie in (0, 1); got {alpha}")
    # Every look of every plan asks again; the integration takes about a second.
    return _boundaries(tuple(t.tolist()), float(alpha), int(points)).copy()


@functools.lru_cache(maxsize=128)
def _boundaries(fractions: tuple[float, ...], alpha: float, points: int) -> np.ndarray:
    t = np.asarray(fractions)
    spent = 2 - 2 * norm.cdf(norm.ppf(1 - alpha / 4) / np.sqrt(t))  # per side, cumulative
    c = np.empty(len(t))
    c[0] = norm.ppf(1 - spent[0])
    grid = np.linspace(-c[0], c[0], points)
    density = norm.pdf(grid)  # of Z_1 on the continuation region
    for k in range(1, len(t)):
        # Z_k given Z_{k-1} = u is normal with mean r u and sd s (Brownian motion).
        r = math.sqrt(t[k - 1] / t[k])
        s = math.sqrt(1 - r * r)
        weights = np.full(points, grid[1] - grid[0])
        weights[[0, -1]] /= 2  # trapezoid rule
        mass = weights * density
        target = spent[k] - spent[k - 1]
        c[k] = brentq(_excess, 0.0, 40.0, args=(mass, grid, r, s, target))
        new = np.linspace(-c[k], c[k], points)
        density = mass @ norm.pdf((new[None, :] - r * grid[:, None]) / s) / s
        grid = new
    return c


def _excess(ck: float, mass, grid, r: float, s: float, target: float) -> float:
    """Probability of first crossing the upper boundary ``ck`` now, less ``target``."""
    return float(mass @ norm.sf((ck - r * grid) / s)) - target


@dataclass(frozen=True)
class PlanTest:
    """One comparison a plan looks at after each stage."""

    claim: str  # C1 ... C4
    label: str  # what is compared, in words
    who: str  # teacher or student
    statistic: str  # a history column, averaged per seed over the last epochs
    arm_a: str  # method of the first arm
    arm_b: str  # method of the second arm
    variant_a: str = "default"
    variant_b: str = "default"
    kind: str = "difference"
    direction: str | None = None  # the paper's: "greater" means a > b
    margin: float | None = None  # equivalence margin, in the statistic's units
    last: int = 20  # epochs averaged per seed
    primary: bool = False

    def __post_init__(self) -> None:
        checks.one_of("kind", self.kind, KINDS)
        checks.one_of("who", self.who, ("teacher", "student"))
        if self.kind == "difference" and self.direction not in DIRECTIONS:
            raise ValueError(
                f"{self.label}: a difference test needs direction one of {DIRECTIONS}; "
                f"got {self.direction!r}"
            )
        if not (isinstance(self.margin, int | float) and self.margin > 0):
            raise ValueError(f"{self.label}: every test needs an equivalence margin > 0")

    @property
    def sign(self) -> int:
        """The claimed sign of a - b: +1, -1, or 0 for a claimed sameness."""
        if self.kind == "equivalence":
            return 0
        return 1 if self.direction == "greater" else -1

    def arms(self) -> tuple[tuple[str, str], tuple[str, str]]:
        """(method, variant) of arm a and of arm b."""
        return (self.arm_a, self.variant_a), (self.arm_b, self.variant_b)


@dataclass(frozen=True)
class Plan:
    """The stopping rule of one pre-registered sweep (its ``[plan]`` table)."""

    experiment: str
    tests: tuple[PlanTest, ...]
    stage_size: int = 10
    max_seeds: int = 10
    alpha: float = 0.05
    registered: str = ""
    note: str = ""
    name: str = ""  # the sweep's name, e.g. "plan-cartpole-polemass"
    # The (method, variant) arms the plan's sweep runs; empty: its tests' arms.
    # A plan may compare with arms that other sweeps run (authors-baselines-*).
    runs: frozenset[tuple[str, str]] = frozenset()
    stages: tuple[int, ...] = field(init=False)

    def __post_init__(self) -> None:
        checks.integer("stage_size", self.stage_size)
        checks.integer("max_seeds", self.max_seeds)
        if self.stage_size < 2 or self.max_seeds < self.stage_size:
            raise ValueError(
                f"need 2 <= stage_size <= max_seeds; got {self.stage_size}, {self.max_seeds}"
            )
        if sum(t.primary for t in self.tests) != 1:
            raise ValueError("a plan needs exactly one primary test")
        sizes = list(range(self.stage_size, self.max_seeds, self.stage_size))
        object.__setattr__(self, "stages", (*sizes, self.max_seeds))

    def rule(self, reading: str = "amended") -> str:
        """The decision rule of this plan under ``reading`` (one of
        :data:`surprise_lib.core.stats.RULES`): "registered" means the rule the plan
        was registered under, which is the amended one for the plans of
        after the amendment (:data:`FIRST_RULE_PLANS`)."""
        checks.one_of("rule", reading, RULES)
        first = reading == "registered" and self.name in FIRST_RULE_PLANS
        return "registered" if first else "amended"

    def run_arms(self) -> frozenset[tuple[str, str]]:
        """The (method, variant) arms this plan's sweep runs."""
        return self.runs or frozenset(arm for t in self.tests for arm in t.arms())

    @property
    def bounds(self) -> np.ndarray:
        """The z boundary of each stage."""
        return boundaries([n / self.max_seeds for n in self.stages], self.alpha)


def plan_from_dict(
    data: dict[str, Any],
    experiment: str,
    source: str = "plan",
    name: str = "",
    runs: frozenset[tuple[str, str]] = frozenset(),
) -> Plan:
    """A :class:`Plan` from a sweep file's ``[plan]`` table (``name``: the
    sweep's; ``runs``: the arms it runs)."""
    data = dict(data)
    tests = data.pop("tests", [])
    allowed = {"stage_size", "max_seeds", "alpha", "registered", "note"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ValueError(f"{source}: unknown plan key(s) {unknown}; allowed: {sorted(allowed)}")
    try:
        parsed = tuple(PlanTest(**t) for t in tests)
    except TypeError as err:
        raise ValueError(f"{source}: bad [[plan.tests]] entry ({err})") from None
    return Plan(experiment=experiment, tests=parsed, name=name, runs=frozenset(runs), **data)


def stage_seeds(plan: Plan, stage: int) -> tuple[int, ...]:
    """The seeds of stages 1 .. ``stage`` (each arm runs all of them)."""
    if not 1 <= stage <= len(plan.stages):
        raise ValueError(f"stage must be 1 .. {len(plan.stages)}; got {stage}")
    return tuple(range(plan.stages[stage - 1]))


def _arm(stats: pd.Series, plan: Plan, method: str, variant: str) -> pd.Series:
    key = (plan.experiment, method, variant)
    try:
        return stats.xs(key, level=["experiment", "method", "variant"])
    except KeyError:
        return stats.iloc[:0]


def level(plan: Plan, stage: int) -> float:
    """The two-sided nominal level of the look after ``stage`` (its boundary as a
    p-value: a test at this level is a crossing)."""
    return float(2 * norm.sf(plan.bounds[stage - 1]))


def look(plan: Plan, table: pd.DataFrame, rule: str = "amended") -> pd.DataFrame:
    """Each test of ``plan`` at its stopping stage in ``table`` (the long table
    of :func:`surprise_lib.experiments.results.load`; see :func:`stopping_stage`): one row
    per test with the stage, seeds per arm, difference, p-values, z, boundary
    and decision (one of :data:`surprise_lib.core.stats.VERDICTS`, or "continue"
    while an undecided test has stages left). ``rule``: see :meth:`Plan.rule`."""
    stage, n = stopping_stage(plan, table, rule)
    return pd.DataFrame([_look_at(plan, test, table, stage, n, rule) for test in plan.tests])


def last_look(plan: Plan, table: pd.DataFrame, rule: str = "amended") -> pd.DataFrame:
    """Each test of ``plan`` at its last complete stage in ``table``, whether or
    not the plan stopped earlier: seeds run past the stopping look change no
    verdict, but this says whether the verdict held with them (the columns of
    :func:`look`)."""
    done = _complete_stages(plan, table)
    stage = done[-1] if done else 0
    n = plan.stages[stage - 1] if stage else 0
    return pd.DataFrame([_look_at(plan, test, table, stage, n, rule) for test in plan.tests])


def stopping_stage(plan: Plan, table: pd.DataFrame, rule: str = "amended") -> tuple[int, int]:
    """The stage at which ``plan`` is read, and its seeds per arm; (0, 0) before
    the first.

    Only stages that every arm of the plan has finished count. The plan stops
    at the first of them whose look decides its primary test; seeds of later
    stages (run ahead, or by hand) change nothing. Until then it is read at
    its last complete stage. ``rule``: see :meth:`Plan.rule`."""
    return stopping(plan, table, rule)[:2]


def stopping(plan: Plan, table: pd.DataFrame, rule: str = "amended") -> tuple[int, int, bool]:
    """:func:`stopping_stage`, and whether the plan has stopped there (it adds
    no more seeds): that look decided its primary test, or that stage is its
    last. Its other tests may be inconclusive there, and stay so."""
    done = _complete_stages(plan, table)
    primary = next(t for t in plan.tests if t.primary)
    for k in done:
        row = _look_at(plan, primary, table, k, plan.stages[k - 1], rule)
        if row["decision"] not in ("continue", "inconclusive"):
            return k, plan.stages[k - 1], True
    if not done:
        return 0, 0, False
    return done[-1], plan.stages[done[-1] - 1], done[-1] == len(plan.stages)


def _finished_seeds(plan: Plan, table: pd.DataFrame) -> dict[tuple[str, str], set[int]]:
    """Per arm (method, variant) of the plan's tests, the seeds it has finished."""
    runs = table[table.experiment == plan.experiment]
    seeds = runs.groupby(["method", "variant"]).seed.unique()
    arms = sorted({arm for t in plan.tests for arm in t.arms()})
    return {arm: {int(s) for s in seeds.get(arm, [])} for arm in arms}


def _complete_stages(plan: Plan, table: pd.DataFrame) -> list[int]:
    """The stages whose seeds every arm of the plan's tests has finished."""
    have = _finished_seeds(plan, table).values()
    return [k for k, n in enumerate(plan.stages, 1) if all(set(range(n)) <= h for h in have)]


def missing_seeds(plan: Plan, table: pd.DataFrame, stage: int) -> dict[str, tuple[int, ...]]:
    """Per arm ("method/variant"), the seeds of stages 1 .. ``stage`` that
    ``table`` holds no finished run of; an arm with none missing is left out."""
    wanted = set(stage_seeds(plan, stage))
    return {
        f"{method}/{variant}": tuple(sorted(wanted - have))
        for (method, variant), have in _finished_seeds(plan, table).items()
        if wanted - have
    }


def _look_at(
    plan: Plan, test: PlanTest, table: pd.DataFrame, stage: int, n: int, rule: str = "amended"
) -> dict:
    """One test of ``plan`` at ``stage`` (its seeds 0 .. n - 1), decided by
    ``plan.rule(rule)``."""
    row: dict[str, Any] = {
        "claim": test.claim, "label": test.label, "kind": test.kind,
        "primary": test.primary, "stage": stage, "stages": len(plan.stages),
        "n_a": n, "n_b": n,
    }  # fmt: skip
    if stage == 0:
        return {**row, "decision": "continue"}
    mine = table[table.experiment == plan.experiment]  # per_seed over all runs is slow
    values = per_seed(mine, test.statistic, last=test.last)
    (ma, va), (mb, vb) = test.arms()
    a_all, b_all = _arm(values, plan, ma, va), _arm(values, plan, mb, vb)
    x = a_all[a_all.index < n].to_numpy(float)
    y = b_all[b_all.index < n].to_numpy(float)
    alpha = level(plan, stage)
    p_welch, _, _ = welch(x, y, alpha)
    p_tost = tost(x, y, test.margin)
    diff = float(x.mean() - y.mean())
    z = math.copysign(norm.isf(p_welch / 2), diff) if p_welch < 1 else 0.0
    decision = decide(test.sign, diff, p_welch, p_tost, alpha, plan.rule(rule))
    if decision == "inconclusive" and stage < len(plan.stages):
        decision = "continue"
    return {**row, "difference": diff, "p_value": p_welch, "tost_p": p_tost, "z": z,
            "boundary": plan.bounds[stage - 1], "nominal_p": alpha,
            "decision": decision}  # fmt: skip


def seed_ranges(seeds: tuple[int, ...] | list[int]) -> str:
    """Seeds as runs of consecutive numbers: (0, 1, 2, 5) -> "0-2, 5"."""
    runs: list[list[int]] = []
    for s in sorted(seeds):
        if runs and s == runs[-1][-1] + 1:
            runs[-1].append(s)
        else:
            runs.append([s])
    return ", ".join(f"{r[0]}-{r[-1]}" if len(r) > 1 else f"{r[0]}" for r in runs)


@dataclass(frozen=True)
class Standing:
    """Where one plan stands (:func:`standing`)."""

    looked: pd.DataFrame  # :func:`look`'s rows
    stage: int  # the stage it is read at (0 before the first)
    seeds_per_arm: int
    decision: str  # the primary test's
    missing: dict[str, tuple[int, ...]]  # per arm, the next stage's seeds not run yet

    @property
    def next_stage(self) -> int | None:
        """The stage to run next; None once the plan has stopped."""
        return self.stage + 1 if self.decision == "continue" else None

    def needs(self) -> str:
        """The missing seeds in words: "ours/default seeds 6-9; ..."."""
        return "; ".join(f"{arm} seeds {seed_ranges(s)}" for arm, s in self.missing.items())


def standing(plan: Plan, table: pd.DataFrame, rule: str = "amended") -> Standing:
    """``plan`` read over ``table``: its tests at the stopping stage, the
    primary test's decision and, while it goes on, the seeds each arm still
    lacks for the next stage (:func:`missing_seeds`). ``rule``: see
    :meth:`Plan.rule`."""
    looked = look(plan, table, rule)
    primary = looked[looked.primary].iloc[0]
    stage = int(primary.stage)
    going_on = primary.decision == "continue"
    return Standing(
        looked=looked,
        stage=stage,
        seeds_per_arm=plan.stages[stage - 1] if stage else 0,
        decision=str(primary.decision),
        missing=missing_seeds(plan, table, stage + 1) if going_on else {},
    )
