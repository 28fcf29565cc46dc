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
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pandas as pd

from surprise_lib.analysis.paper_claims import CLAIMS, MARGINS, Claim, Margin
from surprise_lib.analysis.report import (
    FIGURES,
    code_versions,
    describe,
    titled,
    verdict_table,
    verdict_tables,
)
from surprise_lib.core import checks, seeding
from surprise_lib.core.stats import (
    RULES,
    VERDICTS,
    Comparison,
    compare,
    decide,
    per_seed,
    success_rate,
    tost,
    welch,
    wilson_interval,
)
from surprise_lib.experiments import sequential
from surprise_lib.experiments.sequential import Plan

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
    "titled",
    "verdict_table",
    "verdict_tables",
    "wilson_interval",
]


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


#: The numbers :func:`_judge` computes (NaN while an arm has fewer than 2 seeds).
_JUDGED = (
    "mean_a", "sd_a", "mean_b", "sd_b", "difference", "ci_low", "ci_high", "tost_low",
    "tost_high", "p_value", "p_welch", "p_tost", "power", "seeds_for_80",
)  # fmt: skip

#: The columns of :func:`claims`, in order.
_ORDER = (
    "claim", "task", "who", "arm_a", "arm_b", "n_a", "n_b", "mean_a", "sd_a", "mean_b",
    "sd_b", "difference", "ci_low", "ci_high", "p_value", "test", "verdict", "expected",
    "margin", "p_welch", "p_tost", "tost_low", "tost_high", "power", "seeds_for_80",
    "chapter", "section", "figure", "statistic", "paper", "stage", "level", "registered",
    "final",
)  # fmt: skip


def _judge(claim: Claim, x: np.ndarray, y: np.ndarray, alpha: float, target: float) -> dict:
    n_a, n_b = len(x), len(y)
    row = {"n_a": n_a, "n_b": n_b}
    nan = math.nan
    if n_a < 2 or n_b < 2:  # not testable yet
        row.update(dict.fromkeys(_JUDGED, nan))
        return {**row, "verdict": "inconclusive"}
    if claim.statistic == FOUND_REWARD:  # 0/1 per seed: tests of the two shares
        p_welch, p_tost, low, high, tost_low, tost_high = _shares(x, y, alpha, claim.margin.value)
    else:
        p_welch, low, high = welch(x, y, alpha)
        _, tost_low, tost_high = welch(x, y, 2 * alpha)  # inside ±margin iff TOST decides
        p_tost = tost(x, y, claim.margin.value)
    difference = float(x.mean() - y.mean())
    spread = math.sqrt((x.var(ddof=1) + y.var(ddof=1)) / 2)
    m = claim.margin.value
    return {
        **row,
        "mean_a": float(x.mean()), "sd_a": float(x.std(ddof=1)),
        "mean_b": float(y.mean()), "sd_b": float(y.std(ddof=1)),
        "difference": difference, "ci_low": low, "ci_high": high,
        "tost_low": tost_low, "tost_high": tost_high,
        "p_value": p_tost if claim.direction == 0 else p_welch,
        "p_welch": p_welch, "p_tost": p_tost,
        "power": _power(difference, spread, m, n_a, n_b, alpha, claim.direction),
        "seeds_for_80": _seeds_for(target, difference, spread, m, alpha, claim.direction),
        "verdict": decide(claim.direction, difference, p_welch, p_tost, alpha),
    }  # fmt: skip


def _shares(x: np.ndarray, y: np.ndarray, alpha: float, margin: float) -> tuple[float, ...]:
    """Two arms of 0/1 per seed: Fisher's exact p of their shares, the TOST p
    of the difference of the shares within ±``margin`` (statsmodels'
    ``tost_proportions_2indep``), and Newcombe's intervals of that difference
    at 1 - ``alpha`` and 1 - 2 ``alpha``. The t-based tests would collapse
    where both arms agree within themselves: Welch's interval to a point at 5
    of 5 against 0 of 5, TOST to "equivalent" at 5 of 5 against 2 of 2."""
    from scipy.stats import fisher_exact
    from statsmodels.stats.proportion import (
        confint_proportions_2indep,
        tost_proportions_2indep,
    )

    k_a, k_b, n_a, n_b = int(x.sum()), int(y.sum()), len(x), len(y)
    p = float(fisher_exact([[k_a, n_a - k_a], [k_b, n_b - k_b]]).pvalue)
    with np.errstate(divide="ignore", invalid="ignore"):  # shares of 0 or 1
        p_tost = float(tost_proportions_2indep(k_a, n_a, k_b, n_b, -margin, margin).pvalue)
    bounds = [
        confint_proportions_2indep(k_a, n_a, k_b, n_b, method="newcomb", alpha=level)
        for level in (alpha, 2 * alpha)
    ]
    return p, p_tost, *(float(b) for pair in bounds for b in pair)


def claims(
    results_dir: str | Path,
    *,
    claim: str | None = None,
    alpha: float = 0.05,
    last: int = 20,
    power: float = 0.8,
    table: pd.DataFrame | None = None,
    plans: Iterable[Plan] | str | Path | None = None,
    rule: str = "amended",
) -> pd.DataFrame:
    r"""The verdict table: one row per comparison of :data:`CLAIMS`, judged
    over the runs in ``results_dir``.

    A comparison that a plan test follows (``plans``: a folder of plan files,
    or the plans :func:`~surprise_lib.experiments.sweeps.load_plans` read) is judged on the
    seeds of the plan's :func:`~surprise_lib.experiments.sequential.stopping_stage`, at its
    boundary's level; a row no plan test follows reads the arms a plan runs at
    that stage too, but at ``alpha``. Columns ``stage`` ("2 of 5"; empty without a plan),
    ``level``, ``registered`` (a plan test follows the row) and ``final`` (the
    plan has stopped: :func:`~surprise_lib.experiments.sequential.stopping`) say
    which. Without ``plans`` every row is judged at ``alpha`` on every seed.
    ``rule="registered"``: each plan under its first rule (:data:`~surprise_lib.core.stats.RULES`).

    Each arm gives one number per seed, the mean of the claim's statistic over
    the run's last ``last`` epochs (:func:`per_seed`). Columns: ``claim``
    (C1 to C4 and a sub-label), ``task``, ``who`` (teacher or student),
    ``arm_a``, ``arm_b``, ``n_a``, ``n_b``, ``mean_a``, ``sd_a``, ``mean_b``,
    ``sd_b``, ``difference`` (mean a - mean b) with its Welch ``ci_low`` and
    ``ci_high`` at level 1 - ``alpha``, ``p_value`` of the row's ``test``
    (Welch's t for a claimed difference, TOST at ``margin`` for a claimed
    sameness; for a share of seeds, :data:`FOUND_REWARD`, Fisher's exact test
    and Newcombe's intervals of the difference of shares), ``verdict`` (one
    of :data:`VERDICTS`), then ``expected``,
    ``margin``, ``p_welch``, ``p_tost``, ``tost_low`` and ``tost_high`` (the
    1 - 2 ``alpha`` Welch interval, which lies within ±``margin`` exactly when
    TOST at ``alpha`` shows the arms alike), ``power`` (reached at the observed
    difference and spread: TTestIndPower for the two-sided test, a lower
    bound for TOST), ``seeds_for_80`` (seeds per arm for ``power`` at the
    observed difference and spread; inf when no number of seeds can show
    sameness), ``chapter``, ``section`` (its heading anchor), ``figure``,
    ``statistic`` and ``paper`` (the claim in words). ``claim`` keeps the rows
    whose label starts with it ("C2", "C2 Teachers alike"); ``table`` reuses a table from
    :func:`surprise_lib.experiments.results.load` of the same folder.
    """
    from surprise_lib.experiments import results

    chosen = [c for c in CLAIMS if claim is None or c.claim.startswith(claim)]
    if not chosen:
        labels = ", ".join(dict.fromkeys(c.claim for c in CLAIMS))
        raise ValueError(f"unknown claim {claim!r}; the claims are {labels}")
    if not 0 < power < 1:
        raise ValueError(f"power must be in (0, 1), got {power!r}")
    if table is None:
        table = results.load(results_dir)
    plans = _plans(plans)
    followed = {_plan_key(p.experiment, t): p for p in plans for t in p.tests}
    stopping = _Stopping(table, rule)
    rows = [_claim_row(c, table, last, alpha, power, followed, plans, stopping) for c in chosen]
    return pd.DataFrame(rows)[list(_ORDER)]


def _plans(plans: Iterable[Plan] | str | Path | None) -> tuple[Plan, ...]:
    """``plans`` as a tuple of plans: a folder is read with ``load_plans``."""
    if isinstance(plans, (str, Path)):
        from surprise_lib.experiments.sweeps import load_plans

        return tuple(load_plans(plans))
    plans = tuple(plans or ())
    for p in plans:
        if not isinstance(p, Plan):
            raise TypeError(f"plans must be a folder of plan files or Plan objects; got {p!r}")
    return plans


class _Stopping(dict):
    """Plan -> (stage, seeds per arm, stopped) over ``table``
    (:func:`~surprise_lib.experiments.sequential.stopping`), read once a plan."""

    def __init__(self, table: pd.DataFrame, rule: str) -> None:
        super().__init__()
        checks.one_of("rule", rule, RULES)
        self.table, self.rule = table, rule

    def of(self, plan: Plan) -> tuple[int, int, bool]:
        if plan not in self:
            self[plan] = sequential.stopping(plan, self.table, self.rule)
        return self[plan]


def _claim_row(c: Claim, table: pd.DataFrame, last: int, alpha: float, power: float,
               followed: dict, plans: tuple[Plan, ...], stopping: _Stopping) -> dict:  # fmt: skip
    """One row of :func:`claims`: claim ``c`` judged over ``table``.

    A comparison no plan test follows, with an arm that a plan runs, reads
    that arm at the plan's stopping stage too (so its seeds do not grow
    with a half-run stage), but at ``alpha``: it is a secondary comparison,
    and ``registered`` is False."""
    a, b = (_arm_values(table, c, which, last) for which in ("a", "b"))
    stage, level, final = "", alpha, False
    plan = followed.get((c.task, c.arm("a"), c.arm("b"), c.statistic))
    source, ran = (plan, (True, True)) if plan is not None else _running_plan(plans, c)
    if source is not None:
        k, n, final = stopping.of(source)
        if k:  # before the first look, the seeds there are shown, not judged
            a, b = (v[v.index < n] if r else v for v, r in zip((a, b), ran, strict=True))
        stage = f"{k} of {len(source.stages)}"
        level = sequential.level(plan, k) if plan is not None and k else alpha
    x, y = (v.dropna().to_numpy(float) for v in (a, b))
    m = c.margin.value
    row = {"claim": c.claim, "task": c.task, "who": c.who, "arm_a": c.arm_a,
           "arm_b": c.arm_b, **_judge(c, x, y, level, power)}  # fmt: skip
    if plan is not None and k and "p_welch" in row and not math.isnan(row["p_welch"]):
        # A plan test is decided by its plan's rule (the same as _judge's unless
        # the first registered rule is asked for).
        row["verdict"] = decide(c.direction, row["difference"], row["p_welch"], row["p_tost"],
                                level, plan.rule(stopping.rule))  # fmt: skip
    if source is not None and not k:
        row["verdict"] = "inconclusive"  # the plan's first look is still to come
    row.update(stage=stage, level=level, registered=plan is not None, final=final)
    row["test"] = f"TOST ±{m:g}" if c.direction == 0 else "Welch t"
    if c.statistic == FOUND_REWARD and c.direction != 0:
        row["test"] = "Fisher exact"
    row["expected"] = {1: "a > b", -1: "a < b", 0: f"|a - b| < {m:g}"}[c.direction]
    row.update(margin=m, chapter=c.chapter, section=c.section, figure=c.figure,
               statistic=c.statistic, paper=c.paper)  # fmt: skip
    return row


def _running_plan(plans: tuple[Plan, ...], c: Claim) -> tuple[Plan | None, tuple[bool, bool]]:
    """The plan whose sweep runs an arm of ``c`` on its task (:meth:`Plan.run_arms`),
    if any, and which of the two arms it runs."""
    for p in plans:
        arms = p.run_arms()
        ran = (c.arm("a") in arms, c.arm("b") in arms)
        if p.experiment == c.task and any(ran):
            return p, ran
    return None, (False, False)


def _plan_key(experiment: str, test) -> tuple:
    (ma, va), (mb, vb) = test.arms()
    return experiment, (ma, va), (mb, vb), test.statistic


#: A statistic derived from the history: 1 from the first epoch in which one of
#: the Teacher's episodes earned any reward, else 0. Its per-seed value is the
#: one at the run's last epoch: 1 for a Teacher that ever found the reward.
FOUND_REWARD = "teacher_found_reward"


def _found_reward(runs: pd.DataFrame) -> pd.Series:
    rewarded = runs["teacher_success_rate"].fillna(0) > 0
    return rewarded.groupby(runs["run"]).cummax().astype(float)


def _arm_values(table: pd.DataFrame, c: Claim, which: str, last: int) -> pd.Series:
    """One value per seed of arm ``which`` of claim ``c``, indexed by seed."""
    method, variant = c.arm(which)
    runs = table[(table.experiment == c.task) & (table.method == method)
                 & (table.variant == variant)]  # fmt: skip
    if not len(runs):
        return pd.Series(dtype=float, index=pd.Index([], name="seed"))
    if c.statistic == FOUND_REWARD:  # its value at the last epoch: found during the run
        runs = runs.assign(**{FOUND_REWARD: _found_reward(runs)})
        last = 1
    values = per_seed(runs, c.statistic, last)
    return values.droplevel(["experiment", "method", "variant"])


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

    from surprise_lib.engine.rollout import action_sampler, env_action
    from surprise_lib.experiments import results
    from surprise_lib.learning.policies import make_policy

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
    for episode_seed in seeding.copy_seeds(seed, episodes):
        obs, _ = env.reset(seed=episode_seed)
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
