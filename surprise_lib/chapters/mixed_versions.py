"""Do two code versions give the same results? Batched against single-process
runs, and one CPU model against another.

Batched runs (:func:`surprise_lib.engine.teaching.run_batch`) round their arithmetic
differently from runs of one process each, and over hundreds of epochs the
difference grows into different runs of the same algorithm. Before the two
join one comparison, the same experiments are run both ways (a variant label
keeps them apart, e.g. ``sweeps/fig2-cartpole-batched.toml``) and compared
here, one statistic per seed: Welch's t-test on the means and a two-sample
Kolmogorov-Smirnov test on the distributions, and the mean curves.

The same run (configuration, seed, code) also has another history on another
CPU model, because torch's kernels round differently there: bit-identity holds
within one CPU model only. :func:`cpu_check` asks whether the committed runs
of two CPU models are draws from one distribution.

"Indistinguishable" is only as strong as the seeds behind it, so every check
also says how large a difference it could have found: ``detectable``, the
difference of the means that a two-sided t-test, at its level and with its
seeds and spreads, finds four times in five (:func:`detectable`).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from surprise_lib.core.stats import per_seed, welch

WHO = {"teacher_return": "Teacher", "student_return": "Student"}
#: The columns that name one comparison.
INDEX = ["experiment", "method", "who"]

#: The power at which :func:`detectable` states the smallest difference found.
POWER = 0.8


def detectable(n_a: int, n_b: int, sd_a: float, sd_b: float, alpha: float = 0.05) -> float:
    """The smallest difference of two means that a two-sided t-test at level
    ``alpha`` finds with probability :data:`POWER` (80 %), with ``n_a`` and
    ``n_b`` seeds whose standard deviations are ``sd_a`` and ``sd_b``: the
    standardised effect statsmodels' ``TTestIndPower.solve_power`` gives for
    these arms, times their pooled standard deviation. (That is the power of
    the pooled-variance t-test; Welch's, which the checks use, has about the
    same unless the arms differ much in both size and spread.) A check that
    finds no difference has ruled out little more than differences of this
    size."""
    from statsmodels.stats.power import TTestIndPower

    if n_a < 2 or n_b < 2:
        raise ValueError(f"each arm needs at least 2 seeds, got {n_a} and {n_b}")
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1), got {alpha!r}")
    pooled = np.sqrt(((n_a - 1) * sd_a**2 + (n_b - 1) * sd_b**2) / (n_a + n_b - 2))
    effect = TTestIndPower().solve_power(
        effect_size=None, nobs1=n_a, alpha=alpha, power=POWER, ratio=n_b / n_a,
        alternative="two-sided",
    )  # fmt: skip
    return float(effect * pooled)


def version_check(
    table: pd.DataFrame,
    experiments: tuple[str, ...],
    variants: tuple[str, str] = ("default", "batched"),
    *,
    last: int = 20,
    alpha: float = 0.05,
) -> pd.DataFrame:
    """One row per experiment, method and agent with runs in both ``variants``
    of ``table`` (:func:`surprise_lib.experiments.results.load`): seeds, means and
    standard deviations of the per-seed statistic (mean return over the last
    ``last`` epochs), the difference (first variant minus second), Welch's and
    the Kolmogorov-Smirnov p-values, ``detectable`` (the difference Welch's
    test at ``alpha`` would find with 80 % power with these seeds and spreads,
    :func:`detectable`), and ``same`` (neither test rejects at ``alpha``:
    indistinguishable with these seeds, which is not proof of sameness: a
    difference smaller than ``detectable`` may well be missed)."""
    from scipy.stats import ks_2samp

    rows = []
    for experiment in experiments:
        runs = table[(table.experiment == experiment) & table.variant.isin(variants)]
        for method in sorted(runs.method.unique()):
            for column, who in WHO.items():
                arms = [
                    per_seed(runs[(runs.method == method) & (runs.variant == v)], column, last)
                    for v in variants
                ]
                x, y = (np.asarray(a.dropna(), float) for a in arms)
                if len(x) < 2 or len(y) < 2:
                    continue
                p_welch, _, _ = welch(x, y, alpha)
                p_ks = float(ks_2samp(x, y).pvalue)
                sd_a, sd_b = x.std(ddof=1), y.std(ddof=1)
                rows.append({
                    "experiment": experiment, "method": method, "who": who,
                    "n_a": len(x), "n_b": len(y), "mean_a": x.mean(), "sd_a": sd_a,
                    "mean_b": y.mean(), "sd_b": sd_b, "difference": x.mean() - y.mean(),
                    "p_welch": p_welch, "p_ks": p_ks,
                    "detectable": detectable(len(x), len(y), sd_a, sd_b, alpha),
                    "same": min(p_welch, p_ks) >= alpha,
                })  # fmt: skip
    return pd.DataFrame(rows)


def batching_check(
    table: pd.DataFrame,
    root: str | Path,
    experiments: tuple[str, ...],
    variant: str = "default",
    *,
    last: int = 20,
    alpha: float = 0.05,
) -> pd.DataFrame:
    """The runs of ``experiments`` and ``variant`` in ``table`` (loaded from the
    results folder ``root``) split by how they trained, as their manifests
    say: alone (a) or as members of a batch (b); then :func:`version_check`
    of the two sorts. A pre-registered plan whose later stages ran batched
    mixes the two in one comparison; if the mix is harmless, both sorts are
    draws from one distribution, though their seeds differ. An experiment
    whose runs are all of one sort gives no rows."""
    from surprise_lib.experiments import results

    runs = table[table.experiment.isin(experiments) & (table.variant == variant)]
    batched = {r for r in runs.run.unique() if results.read_manifest(Path(root) / r).get("batch")}
    split = runs.assign(variant=np.where(runs.run.isin(batched), "batched", "alone"))
    return version_check(split, experiments, ("alone", "batched"), last=last, alpha=alpha)


def cpu_check(
    table: pd.DataFrame,
    root: str | Path,
    variant: str = "default",
    *,
    minimum: int = 5,
    alone_only: bool = False,
    last: int = 20,
    alpha: float = 0.05,
) -> pd.DataFrame:
    """:func:`version_check` of the runs of ``variant`` in ``table`` (loaded
    from the results folder ``root``), split by the CPU model their manifests
    name: the model with more runs (a; on a tie, the first by name) against the
    other (b), for every
    experiment with at least ``minimum`` runs on each. Its column ``cpus``
    names the two. In the committed results the CPU model goes with the code
    version and the seeds each machine ran, so a row that differs says the
    two groups differ, not that the CPU made them.

    ``alone_only`` keeps only the runs trained alone (manifests without a
    ``batch`` entry), so that batching, which changes the arithmetic too, is
    not mixed into the comparison of the two CPU models."""
    from surprise_lib.experiments import results

    runs = table[table.variant == variant]
    manifests = {r: results.read_manifest(Path(root) / r) for r in runs.run.unique()}
    if alone_only:
        runs = runs[runs.run.isin([r for r, m in manifests.items() if not m.get("batch")])]
    cpu = pd.Series({r: manifests[r].get("cpu") for r in runs.run.unique()}, dtype=object)
    rows = []
    for experiment in sorted(runs.experiment.unique()):
        here = runs[runs.experiment == experiment]
        counts = cpu[here.run.unique()].value_counts()
        counts = counts[counts >= minimum]
        models = sorted(counts.index, key=lambda m: (-counts[m], m))[:2]
        if len(models) < 2:
            continue
        label = here.run.map(cpu).map({models[0]: "a", models[1]: "b"})
        split = here[label.notna()].assign(variant=label[label.notna()])
        found = version_check(split, (experiment,), ("a", "b"), last=last, alpha=alpha)
        rows.append(found.assign(cpus=f"{models[0]} (a), {models[1]} (b)"))
    return pd.concat(rows, ignore_index=True) if rows else pd.DataFrame()


def version_table(check: pd.DataFrame) -> pd.DataFrame:
    """A :func:`version_check` (or :func:`batching_check`, :func:`cpu_check`)
    as a page shows it, narrow enough for the text column: per experiment,
    method and agent, the seeds of (a) and (b), the mean ± standard deviation
    of each, the two p-values in one column, ``detectable ±`` (the difference of the means
    the check finds with 80 % power: a true difference of this size, either
    way, escapes the t-test one time in five) and ``same`` (the difference
    of the means is left to the reader: with it the table is wider than the
    column)."""

    def spread(mean: float, sd: float) -> str:
        return f"{mean:.1f}\u00a0± {sd:.1f}"  # wrapped, if at all, after the ±

    p = _p
    rows = [{
        "experiment": r.experiment, "method": r.method, "who": r.who,
        "seeds (a / b)": f"{r.n_a}\u00a0/\u00a0{r.n_b}",
        "a": spread(r.mean_a, r.sd_a), "b": spread(r.mean_b, r.sd_b),
        "p (Welch / KS)": f"{p(r.p_welch)}\u00a0/ {p(r.p_ks)}",
        "detectable ±": f"{r.detectable:.1f}", "same": r.same,
    } for r in check.itertuples()]  # fmt: skip
    columns = ["seeds (a / b)", "a", "b", "p (Welch / KS)", "detectable ±", "same"]
    return pd.DataFrame(rows, columns=INDEX + columns).set_index(INDEX)


def _p(x: float) -> str:
    return "< 0.001" if x < 0.001 else f"{x:.3f}"


def _named(r) -> str:
    """A comparison's name and its two means, as the readings open."""
    return f"{r.experiment} ({r.method}, {r.who}): {r.mean_a:.1f} (a) against {r.mean_b:.1f} (b)"


def _parted_readings(parted: pd.DataFrame, keyed: pd.DataFrame | None) -> list[str]:
    """Each row that parts on the fewer seeds, and whether it still parts in
    ``keyed`` (the wider check, indexed by :data:`INDEX`)."""
    readings = []
    for r in parted.itertuples():
        head = f"{_named(r)}, Welch / KS p {_p(r.p_welch)} / {_p(r.p_ks)}"
        key = (r.experiment, r.method, r.who)
        if keyed is None or key not in keyed.index:
            readings.append(f"{head}, with no wider comparison")
            continue
        w = keyed.loc[key]
        holds = "and still parts" if not w.same else "but not"
        readings.append(
            f"{head}, {holds} over {w.n_a} and {w.n_b} seeds (p {_p(w.p_welch)} / {_p(w.p_ks)})"
        )
    return readings


def _late_readings(narrow: pd.DataFrame, parted: pd.DataFrame, wide: pd.DataFrame) -> list[str]:
    """Each row that parts over more seeds only (more runs, so more power),
    with its p on the fewer."""
    few = narrow.set_index(INDEX)
    seen = set(map(tuple, parted[INDEX].to_numpy()))
    late = []
    for w in wide[~wide.same.astype(bool)].itertuples() if len(wide) else ():
        key = (w.experiment, w.method, w.who)
        if key in seen:
            continue
        there = (
            f"p {_p(few.loc[key].p_welch)} / {_p(few.loc[key].p_ks)} on the fewer"
            if key in few.index
            else "with no narrower comparison"
        )
        late.append(
            f"{_named(w)} over {w.n_a} and {w.n_b} seeds, Welch / KS p "
            f"{_p(w.p_welch)} / {_p(w.p_ks)} ({there})"
        )
    return late


def partings(narrow: pd.DataFrame, wide: pd.DataFrame, alpha: float = 0.05) -> str:
    """The reading of a :func:`version_check` on a few seeds (``narrow``) against
    the same comparisons over more seeds (``wide``), in words: which rows of
    ``narrow`` tell the versions apart, whether each still does in ``wide``,
    which rows part in ``wide`` only, and how often one or more of ``k`` rows
    part by chance alone when the versions are the same (at least
    ``1 - (1 - alpha)^k`` for ``k`` independent rows, each tested at ``alpha``;
    a row parts when either of its two tests rejects, so its own chance is
    ``alpha`` or more)."""
    k = len(narrow)
    if k == 0:
        return ""
    level = f"{100 * alpha:g}\u00a0%"
    many = "comparison" if k == 1 else "comparisons"
    keyed = wide.set_index(INDEX) if len(wide) else None
    parted = narrow[~narrow.same.astype(bool)]
    late = _late_readings(narrow, parted, wide)
    if parted.empty and not late:
        wider = ", on these seeds or over more" if keyed is not None else ""
        return f"None of the {k} {many} tells the versions apart at {level}{wider}."
    if parted.empty:
        text = f"None of the {k} {many} tells the versions apart at {level} on these seeds"
    else:
        verb = "tells" if len(parted) == 1 else "tell"
        text = f"{len(parted)} of the {k} {many} {verb} the versions apart at {level}: "
        text += "; ".join(_parted_readings(parted, keyed))
    if late:
        verb = "parts" if len(late) == 1 else "part"
        text += f". Over more seeds only, {len(late)} {verb}: " + "; ".join(late)
    chance = 1 - (1 - alpha) ** k
    text += (
        f". With {k} {many} at {level} each, one or more part by chance alone at "
        f"least {100 * chance:.0f}\u00a0% of the time when the versions are the same, "
        "if the comparisons are independent (a Student's return follows its "
        "Teacher's, so partings come in groups)"
    )
    if not parted.empty:
        text += ": a parting that does not hold over more seeds belongs to the draw of the fewer"
    if late:
        text += (
            (", and" if not parted.empty else ":")
            + " a parting over more seeds only is either that chance or a difference "
            "of the versions too small for the fewer seeds to show"
        )
    return text + "."


def version_figure(
    table: pd.DataFrame,
    experiments: tuple[str, ...],
    variants: tuple[str, str] = ("default", "batched"),
    labels: tuple[str, str] = ("one process per run", "batched"),
) -> plt.Figure:
    """Mean return per epoch of each variant, one panel per experiment and
    agent, each method's two versions in one colour (solid, dashed)."""
    from surprise_lib.chapters.plots import METHOD_COLOURS, METHOD_NAMES

    fig, axes = plt.subplots(
        len(experiments), 2, figsize=(8.4, 3.2 * len(experiments)), squeeze=False
    )
    for row, experiment in zip(axes, experiments, strict=True):
        runs = table[(table.experiment == experiment) & table.variant.isin(variants)]
        for ax, (column, who) in zip(row, WHO.items(), strict=True):
            for method in sorted(runs.method.unique()):
                for variant, label, style in zip(variants, labels, ("-", "--"), strict=True):
                    part = runs[(runs.method == method) & (runs.variant == variant)]
                    if part.empty:
                        continue
                    mean = part.groupby("epoch")[column].mean()
                    name = f"{METHOD_NAMES.get(method, method)}, {label} ({part.seed.nunique()})"
                    ax.plot(mean.index, mean.values, style, color=METHOD_COLOURS.get(method),
                            label=name)  # fmt: skip
            ax.set(title=f"{experiment}: {who}", xlabel="epoch", ylabel="mean return")
            ax.legend()
    fig.suptitle(f"Mean return per epoch: {labels[1]} against {labels[0]}")
    fig.tight_layout()
    return fig
