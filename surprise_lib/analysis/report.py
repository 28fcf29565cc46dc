"""The claims table for readers: its columns in words, a plain reading of the
verdicts, and the code versions and CPUs behind each figure.

:func:`surprise_lib.analysis.verdicts.claims` computes the verdicts; these functions
only show them (the Reproduction report and chapters 8-11 call them through
:mod:`surprise_lib.analysis.verdicts`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from pandas.io.formats.style import Styler

__all__ = [
    "CLAIM_WORDS",
    "FIGURES",
    "baselines_reading",
    "code_versions",
    "describe",
    "finished_manifests",
    "glance_table",
    "plan_commits",
    "summary_lines",
    "support",
    "titled",
    "verdict_table",
    "verdict_tables",
]


#: What a table shows where an arm has too few seeds for a number.
MISSING = "–"


def _p(p: float) -> str:
    if not np.isfinite(p):
        return MISSING
    return "< 0.001" if p < 0.001 else f"{p:.3f}"


def _num(x: float) -> str:
    if not np.isfinite(x):
        return MISSING
    return f"{x:+.3g}" if abs(x) < 1 else f"{x:+.1f}"


def _stage(stage: str, level: float, registered: bool = True) -> str:
    if not stage:
        return ""
    if stage.startswith("0 "):
        return f"before stage 1 (of {stage.split()[-1]})"
    if not registered:
        return f"{stage}, not a plan test ({_p(level)})"
    return f"{stage} ({_p(level)})"


def interval(row: pd.Series) -> str:
    """A row of :func:`surprise_lib.analysis.verdicts.claims`: its difference with the
    interval of the test that decides it. That is the (1 - level) Welch
    interval, except for an *equivalent* verdict, whose TOST at the level goes
    with the (1 - 2 level) interval, inside ±margin by construction."""
    if not np.isfinite(row.difference):
        return MISSING
    if row.verdict == "equivalent":
        low, high, tag = row.tost_low, row.tost_high, " (TOST)"
    else:
        low, high, tag = row.ci_low, row.ci_high, ""
    return f"{_num(row.difference)} [{_num(low)}, {_num(high)}]{tag}"


def verdict_table(rows: pd.DataFrame) -> pd.DataFrame:
    """The rows of :func:`claims` as a chapter shows them: one line per
    comparison, means ± standard deviations, the difference with its
    interval, both p-values, the deciding test, the stage of a pre-registered
    plan with the level of its look, and the verdict."""

    def spread(mean: pd.Series, sd: pd.Series) -> list[str]:
        return [MISSING if not np.isfinite(m) else
                f"{m:.3g} ± {s:.2g}" if abs(m) < 1 else f"{m:.1f} ± {s:.1f}"
                for m, s in zip(mean, sd, strict=True)]  # fmt: skip

    return pd.DataFrame({
        "claim": rows.claim, "task": rows.task, "who": rows.who,
        "a vs b": rows.arm_a + " vs " + rows.arm_b,
        "seeds": rows.n_a.astype(str) + " / " + rows.n_b.astype(str),
        "a": spread(rows.mean_a, rows.sd_a), "b": spread(rows.mean_b, rows.sd_b),
        "difference [CI at the level]": [interval(r) for r in rows.itertuples()],
        "p (Welch)": rows.p_welch.map(_p), "p (TOST)": rows.p_tost.map(_p),
        "test": rows.test,
        "plan stage (level)": [_stage(st, lv, reg) for st, lv, reg
                               in zip(rows.get("stage", [""] * len(rows)),
                                      rows.get("level", [0.05] * len(rows)),
                                      rows.get("registered", [True] * len(rows)),
                                      strict=True)],
        "verdict": rows.verdict,
    }).set_index(["claim", "task", "who"])  # fmt: skip


#: The two tables a chapter shows :func:`verdict_table` in, by their columns:
#: side by side, all of them are wider than the text column.
VERDICT_PARTS = {
    "seeds, means and difference": [
        "plan stage (level)", "seeds", "a", "b", "difference [CI at the level]",
    ],
    "tests and verdict": ["test", "p (Welch)", "p (TOST)", "verdict"],
}  # fmt: skip


def verdict_tables(rows: pd.DataFrame, title: str) -> list[Styler]:
    """:func:`verdict_table` of ``rows`` as a chapter shows it, in two tables
    (:data:`VERDICT_PARTS`) that each fit the text column, titled ``title`` and
    what the table holds. Both name a row by its claim, task, agent and arms;
    whichever of these all rows share moves from the index to the title (a
    single row keeps its arms)."""
    table = verdict_table(rows).set_index("a vs b", append=True)
    names = list(table.index.names)
    shared = [name for name in names if table.index.unique(name).size == 1][: len(names) - 1]
    if shared:
        title = f"{title} ({', '.join(str(table.index.unique(n)[0]) for n in shared)})"
        table = table.droplevel(shared)
    # A mean ± sd wraps after its ±, if at all.
    table = table.assign(**{c: table[c].str.replace(" ± ", "\u00a0± ") for c in ("a", "b")})
    shown = []
    for part, columns in VERDICT_PARTS.items():
        styler = titled(table[columns], f"{title}: {part}")
        if "seeds" in columns:  # "10 / 10" on one line
            styler = styler.set_properties(subset=["seeds"], **{"white-space": "nowrap"})
        shown.append(styler)
    return shown


def _shown(x: object, digits: int) -> str:
    """A number as a table shows it: whole numbers without decimals, others to
    ``digits`` significant digits (large ones to the unit); anything else as is."""
    if isinstance(x, float | np.floating) and np.isfinite(x):
        if float(x).is_integer() and abs(x) < 1e15:
            return f"{x:.0f}"
        return f"{x:.{digits}g}" if abs(x) < 10**digits else f"{x:.0f}"
    return str(x)


def titled(table: pd.DataFrame | pd.Series | Styler, title: str, digits: int = 4) -> Styler:
    """``table`` with ``title`` as its caption, as a chapter shows a table.

    A Styler keeps its own formats; the numbers of a DataFrame or Series (and
    of its index and columns) are shown by :func:`_shown`, missing ones as "–".
    """
    if isinstance(table, Styler):
        return table.set_caption(title)
    frame = table.to_frame() if isinstance(table, pd.Series) else table

    def shown(x: object) -> str:
        return _shown(x, digits)

    styler = frame.style.format(shown, na_rep="–")
    styler = styler.format_index(shown, axis=0).format_index(shown, axis=1)
    return styler.set_caption(title)


def describe(rows: pd.DataFrame) -> str:
    """The rows of :func:`claims` in words, one line each, for a chapter to print."""

    def p_is(p: float) -> str:
        return _p(p) if p < 0.001 else f"= {_p(p)}"

    return "\n".join(
        f"{r.claim}, {r.task}, {r.who} ({r.arm_a} vs {r.arm_b}, {r.n_a} and {r.n_b} seeds): "
        f"{r.verdict}; difference {interval(r)}, "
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
    (distinct CPU models), and each commit (git's short form, 7 characters)
    with its number of runs, in the order of the runs' start.
    """
    from surprise_lib.core import checks

    checks.one_of("per", per, ("experiment", "figure"))
    done = finished_manifests(results_dir)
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
        counts = runs.git_commit.str[:7].value_counts(sort=False)
        rows.append({
            "figure": figure, "experiment": experiment, "variant": variant,
            "runs": len(runs), "commits": runs.git_commit.nunique(),
            "fingerprints": runs.code_fingerprint.nunique(), "cpus": runs.cpu.nunique(),
            "commit (runs)": ", ".join(f"{c} ({n})" for c, n in counts.items()),
        })  # fmt: skip
    table = pd.DataFrame(rows)
    return table.drop(columns=["experiment", "variant"]) if per == "figure" else table


def finished_manifests(results_dir: str | Path) -> pd.DataFrame:
    """The manifests of the finished runs under ``results_dir``, one row each."""
    from surprise_lib.experiments import results

    root = Path(results_dir)
    if not root.is_dir():
        raise ValueError(f"{root}: no such results folder")
    manifests = [results.read_manifest(d) for d in results.run_dirs(root)]
    return pd.DataFrame([m for m in manifests if m["status"] == "done"])


def plan_commits(results_dir: str | Path, plan, finished: pd.DataFrame | None = None) -> pd.Series:
    """The git commits (12 characters) that made the finished runs of ``plan``'s
    arms, with their numbers of runs, ordered by each commit's latest run.

    The last entry is the commit to run the plan's next stage from, so that a
    stage adds no code version of its own; the Reproduction report checks
    versions against each other where it can. ``finished`` reuses the
    manifests of :func:`finished_manifests`."""
    done = finished_manifests(results_dir) if finished is None else finished
    arms = plan.run_arms()  # the arms its sweep runs, not those it compares with
    if done.empty:
        return pd.Series(dtype=int, name="runs")
    arm = pd.Series(list(zip(done.method, done.variant, strict=True)), index=done.index)
    mine = done[(done.experiment == plan.experiment) & arm.isin(arms)]
    latest = mine.groupby(mine.git_commit.str[:12]).started.max().sort_values()
    counts = mine.git_commit.str[:12].value_counts()
    return counts.reindex(latest.index).rename("runs").rename_axis("commit")


#: Each claim of the paper in one sentence, for :func:`summary_lines`.
CLAIM_WORDS = {
    "C1": (
        "with identical agents, the balancing Teacher learns as well as surprise "
        "maximisation, and TRPO and PPO without a surprise bonus fail"
    ),
    "C2": (
        "with a differently built Student, the balancing Teacher's Student earns more "
        "than the surprise maximiser's (MountainCar excepted), while the Teachers learn alike"
    ),
    "C3": "on MountainCar the balancing Teacher demonstrates larger forces to its weaker Student",
    "C4": "on HalfCheetah a heavier Student weight (η0_S 0.005 against 0.001) helps the Student",
}


def support(row) -> str:
    """Whether one row of :func:`claims` speaks for its claim ("for"), against it
    ("against") or neither yet ("open"). A claimed difference is supported when
    *reproduced*; *contradicted* or *equivalent* (an effect of the margin's size
    ruled out) go against it. A claimed sameness is supported when *equivalent*
    and contradicted when *contradicted*."""
    sameness = str(row.expected).startswith("|")
    if row.verdict == "inconclusive":
        return "open"
    if sameness:
        return "for" if row.verdict == "equivalent" else "against"
    return "for" if row.verdict == "reproduced" else "against"


def _where(rows: pd.DataFrame) -> str:
    """ "cartpole (teacher, ours vs trpo)" for each row, joined in words."""
    parts = [f"{r.task} ({r.who}, {r.arm_a} vs {r.arm_b})" for r in rows.itertuples()]
    return parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + " and " + parts[-1]


def summary_lines(rows: pd.DataFrame) -> list[str]:
    """One line of Markdown per claim (C1 to C4) of :func:`claims`' rows: what
    the paper says, what the runs here say (the comparisons for, against and
    still open, named where they decide), and a verdict in words: *holds*
    (some for, none against), *does not hold* (some against, none for),
    *holds in part* (both), *undecided* (all open)."""
    lines = []
    for claim, words in CLAIM_WORDS.items():
        mine = rows[rows.claim.str.startswith(claim)]
        if mine.empty:
            continue
        said = mine.apply(support, axis=1)
        n_for, n_against = int((said == "for").sum()), int((said == "against").sum())
        n_open = int((said == "open").sum())
        if n_for and n_against:
            verdict = "holds in part"
        elif n_for:
            verdict = "holds"
        elif n_against:
            verdict = "does not hold"
        else:
            verdict = "undecided"
        many = "comparisons" if len(mine) > 1 else "comparison"
        found = [f"{len(mine)} {many}: {n_for} for, {n_against} against, {n_open} open"]
        if n_for:
            found.append(f"for: {_where(mine[said == 'for'])}")
        if n_against:
            found.append(f"against: {_where(mine[said == 'against'])}")
        lines.append(f"**{claim} {verdict}.** The paper: {words}. Here, {'; '.join(found)}.")
    return lines


def glance_table(rows: pd.DataFrame) -> pd.DataFrame:
    """The verdict table as the report shows it: the verdict first, then the
    claim (a link to the chapter section that tests it) and its figure, task,
    agent, arms and seeds, the difference with the interval of the deciding
    test, Welch's p (the difference test), TOST's p with its margin (the
    sameness test) and the stage of a plan."""

    def linked(row) -> str:
        return f'<a href="{row.chapter}.html#{row.section}">{row.claim}</a> ({row.figure})'

    return pd.DataFrame({
        "verdict": rows.verdict,
        "claim": [linked(r) for r in rows.itertuples()],
        "task": rows.task, "who": rows.who,
        "a vs b": rows.arm_a + " vs " + rows.arm_b,
        "seeds": rows.n_a.astype(str) + "\u00a0/\u00a0" + rows.n_b.astype(str),
        "a − b [CI]": [interval(r) for r in rows.itertuples()],
        "Welch p": rows.p_welch.map(_p),
        "TOST p (margin)": [f"{_p(p)} (±{m:g})" for p, m in zip(rows.p_tost, rows.margin,
                                                                strict=True)],
        "plan stage": rows.stage.where(rows.stage != "", "no plan"),
    })  # fmt: skip


def baselines_reading(authors: pd.DataFrame, ours: pd.DataFrame) -> str:
    """In words, per task: whether TRPO and PPO fail when trained with the
    authors' baseline settings. ``authors`` are the claims rows "C1 baselines
    fail (authors' baseline settings)", ``ours`` the rows "C1 baselines fail"
    with the library's settings (for the baselines' own late returns)."""
    parts = []
    for task in dict.fromkeys(authors.task):
        rows = authors[authors.task == task]
        if (rows.n_b < 2).all():
            parts.append(f"On {task} the authors'-way baselines have no runs yet.")
            continue
        said = rows.apply(support, axis=1)
        n_for = int((said == "for").sum())
        baselines = []
        for arm in dict.fromkeys(rows.arm_b):
            method = arm.split("/")[0]
            theirs = rows[rows.arm_b == arm].iloc[0]
            mine = ours[(ours.task == task) & (ours.arm_b == method)]
            versus = f", against {mine.mean_b.iloc[0]:.1f} with the library's" if len(mine) else ""
            baselines.append(
                f"{method.upper()} ends at a late mean return of {theirs.mean_b:.1f}"
                f" ({theirs.n_b} seeds){versus}"
            )
        if n_for == len(rows):
            verdict = "they fail: every surprise-driven Teacher earns more"
        elif n_for:
            verdict = f"they fail in part: {n_for} of {len(rows)} comparisons show the gap"
        else:
            verdict = "they do not fail: no surprise-driven Teacher earns significantly more"
        parts.append(
            f"On {task}, trained the authors' way, {verdict}. " + "; ".join(baselines) + "."
        )
    return " ".join(parts)
