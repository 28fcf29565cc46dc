"""The eta grid: the two surprise weights' runs as tables and figures (chapter 11).

The ``eta-grid`` sweep (:data:`surprise_lib.experiments.sweeps.SWEEPS`) runs ``ours`` at
every pair of eta0_T and eta0_S values of :func:`~surprise_lib.experiments.sweeps.eta_grid_values`.
:func:`grid_runs` reads those runs back, :func:`final_returns` reduces them to
one number per cell (the mean over seeds of each run's last 20 epochs), and
:func:`cell_figure` draws one cell: its learning curves beside heat maps of the
whole grid with the cell marked. The sliders of :mod:`surprise_lib.chapters.explorer`
show these figures.
"""

from __future__ import annotations

import io
import os
import re
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.patches import Rectangle
from PIL import Image, PngImagePlugin
from scipy.stats import ttest_ind_from_stats

from surprise_lib.analysis.verdicts import compare, per_seed, wilson_interval
from surprise_lib.chapters import figure_text, plots
from surprise_lib.core import checks
from surprise_lib.core.stats import mean_half_width
from surprise_lib.envs import EPISODE_STEPS, EXPERIMENTS, MOUNTAINCAR
from surprise_lib.experiments.results import ResultsError, load
from surprise_lib.experiments.sweeps import ETA_GRID_EXPERIMENTS, ETA_MULTIPLIERS, eta_grid_values

__all__ = [
    "along_student_weight",
    "best_return",
    "book_grid",
    "cell_figure",
    "complete",
    "detectable_difference",
    "final_returns",
    "final_table",
    "goal_shares",
    "goal_table",
    "GRIDS",
    "GRID_SEEDS",
    "grid_runs",
    "differs_from_paper",
    "png",
    "pooled",
]

# A grid variant's folder name, as each grid's sweep writes it: the closed 3-seed
# grid of the retired fast loops (sweep eta-grid), and the 10-seed grid of the
# one engine (sweep eta-grid-engine), each a code version of its own.
_CELL = r"eta0_teacher=[0-9.e+-]+,eta0_student=[0-9.e+-]+"
GRIDS = {"3-seed": re.compile(_CELL), "engine": re.compile("engine," + _CELL)}
#: The seeds a cell of each grid holds once its sweep is done.
GRID_SEEDS = {"3-seed": 3, "engine": 10}
LAST = 20  # epochs averaged per run: the book's statistic, as in chapters 8-10
#: The width in CSS px at which chapter 11's sliders show a cell's image at a
#: 1280 px window: the widget box stretches the image to the cell's output
#: area (688 px) less its margins, whatever the image's own width.
SHOWN_PX = 684
# Drawn 684 px wide (9.5 inches at 72 dpi), the image is shown at its own
# size, not resampled, and text of 10 pt appears at 10 px
# (figure_text.LEGIBLE_PX is the least allowed).
_FIGSIZE = (SHOWN_PX / 72, 7.0)
_DPI = 72
_TEXT_PT = 10.0  # the cells' values and the heat maps' tick labels
_SMALL_PT = 9.0  # the cells' intervals, at 9 px the least legible size


def grid_runs(root: str | os.PathLike, experiment: str, grid: str = "3-seed") -> pd.DataFrame:
    """Every finished run of one eta grid (:data:`GRIDS`) for ``experiment``
    under the results folder ``root``: the long table of
    :func:`surprise_lib.experiments.results.load` (one row per epoch and run; ``run``
    relative to ``root``) with float columns ``eta0_teacher`` and ``eta0_student``.

    An experiment with no grid runs yet gives an empty table, so a reader
    whose sweep is half done still sees the cells that exist.
    """
    checks.one_of("experiment", experiment, EXPERIMENTS)
    label = GRIDS[checks.one_of("grid", grid, GRIDS)]
    folder = Path(root, experiment, "ours")
    try:
        table = load(folder) if folder.is_dir() else pd.DataFrame()
    except ResultsError as err:
        if "no finished runs" not in str(err):
            raise
        table = pd.DataFrame()
    if not table.empty:
        table = table[table.variant.str.fullmatch(label)].copy()
    if table.empty:  # no runs, or only other sweeps' runs of this experiment
        columns = ["experiment", "variant", "run", "seed", "epoch", "eta0_teacher", "eta0_student"]
        return pd.DataFrame(columns=columns)
    for name in ("eta0_teacher", "eta0_student"):
        table[name] = table[name].astype(float)
    table["run"] = f"{experiment}/ours/" + table["run"]  # relative to ``root``
    return table


def complete(root: str | os.PathLike, grid: str) -> bool:
    """Whether every cell of both grid tasks holds at least :data:`GRID_SEEDS`
    finished seeds of ``grid`` under the results folder ``root``."""
    for experiment in ETA_GRID_EXPERIMENTS:
        runs = grid_runs(root, experiment, grid)
        etas_t, etas_s = eta_grid_values(experiment)
        seeds = runs.groupby(["eta0_teacher", "eta0_student"]).seed.nunique()
        if any(seeds.get((t, s), 0) < GRID_SEEDS[grid] for t in etas_t for s in etas_s):
            return False
    return True


def book_grid(root: str | os.PathLike) -> str:
    """The grid chapter 11 reads: the one engine's 10-seed grid once every cell
    of it exists, the closed 3-seed grid until then, so that the chapter never
    reads a grid half made."""
    return "engine" if complete(root, "engine") else "3-seed"


def final_returns(runs: pd.DataFrame, column: str) -> pd.DataFrame:
    """Per cell of the grid: ``mean``, ``std`` and ``seeds`` of ``column``
    averaged over each run's last 20 epochs, and ``low`` and ``high``, the
    mean's t 95 % interval (NaN for one seed); index eta0_teacher, eta0_student."""
    if runs.empty:
        index = pd.MultiIndex.from_arrays([[], []], names=["eta0_teacher", "eta0_student"])
        return pd.DataFrame(columns=["mean", "std", "seeds", "low", "high"], index=index)
    stats = (
        _per_run(runs, column)
        .groupby(["eta0_teacher", "eta0_student"])["value"]
        .agg(["mean", "std", "count"])
        .rename(columns={"count": "seeds"})
    )
    half = mean_half_width(stats["std"], stats.seeds)
    return stats.assign(low=stats["mean"] - half, high=stats["mean"] + half)


def goal_shares(runs: pd.DataFrame, column: str = "teacher_return") -> pd.DataFrame:
    """Per cell: ``seeds``, how many ``reached`` the goal (final ``column``
    above 0), their ``share`` and its Wilson 95 % interval ``low`` to ``high``."""
    if runs.empty:
        return pd.DataFrame(columns=["seeds", "reached", "share", "low", "high"])
    per_run = _per_run(runs, column)
    cells = per_run.assign(reached=per_run.value > 0).groupby(["eta0_teacher", "eta0_student"])
    table = cells.reached.agg(seeds="count", reached="sum")
    pairs = zip(table.reached, table.seeds, strict=True)
    bounds = [wilson_interval(int(k), int(n)) for k, n in pairs]
    return table.assign(
        share=table.reached / table.seeds,
        low=[b[0] for b in bounds],
        high=[b[1] for b in bounds],
    )


def differs_from_paper(finals: pd.DataFrame, experiment: str) -> pd.Series:
    """Per cell of ``finals`` (:func:`final_returns`): whether it differs from
    the paper's cell, that is, whether Welch's 95 % interval of the difference
    of their means excludes 0 (Welch's p below 0.05, from scipy). False where
    either cell has fewer than two seeds, where both have no spread, and for
    the paper's cell itself.

    (A cell's own interval against the paper's cell's mean would call two
    cells different whenever one has no spread, as a cell whose every seed
    reached MountainCar's flag has none.)"""
    etas_t, etas_s = eta_grid_values(experiment)
    paper = (etas_t[ETA_MULTIPLIERS.index(1.0)], etas_s[ETA_MULTIPLIERS.index(1.0)])
    if finals.empty or paper not in finals.index:
        return pd.Series(False, index=finals.index, dtype=bool)
    ref = finals.loc[paper]
    n = finals.seeds.astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        _, p = ttest_ind_from_stats(
            finals["mean"].to_numpy(float), finals["std"].to_numpy(float), n.to_numpy(),
            float(ref["mean"]), float(ref["std"]), float(ref.seeds), equal_var=False,
        )  # fmt: skip
    p = pd.Series(p, index=finals.index)
    spread = (finals["std"].astype(float) > 0) | (float(ref["std"]) > 0)  # else no test
    return ((p < 0.05) & spread & (n > 1) & (float(ref.seeds) > 1)).astype(bool)


def detectable_difference(
    runs: pd.DataFrame, column: str, power: float = 0.8, alpha: float = 0.05
) -> tuple[float, float]:
    """What a grid can tell apart: the difference between two cells' mean final
    ``column`` that a two-sided t test at level ``alpha`` finds with probability
    ``power`` (statsmodels' :class:`~statsmodels.stats.power.TTestIndPower`), at
    the grid's fewest seeds per cell and its typical spread within a cell (the
    root mean of the cells' variances). Returns (difference, spread); NaN for
    a grid with no cell of two seeds."""
    from statsmodels.stats.power import TTestIndPower

    finals = final_returns(runs, column)
    finals = finals[finals.seeds > 1]
    if finals.empty:
        return float("nan"), float("nan")
    spread = float(np.sqrt((finals["std"].astype(float) ** 2).mean()))
    seeds = int(finals.seeds.min())
    effect = TTestIndPower().solve_power(nobs1=seeds, alpha=alpha, power=power, ratio=1.0)
    return float(effect) * spread, spread


def _per_run(runs: pd.DataFrame, column: str) -> pd.DataFrame:
    """One row per run: its cell and its mean ``column`` over its last epochs."""
    finals = per_seed(runs, column, LAST).rename("value").reset_index()
    cells = runs.groupby("variant")[["eta0_teacher", "eta0_student"]].first()
    return finals.join(cells, on="variant")


def goal_pairs(runs: pd.DataFrame) -> dict[str, int]:
    """Over every run of ``runs``, Teacher and Student side by side: ``teachers``,
    the runs whose Teacher earned the goal (final return above 0), ``followed``,
    how many of their Students earned it too, and ``alone``, the Students that
    earned it in the other ``runs - teachers`` runs, whose Teacher did not."""
    finals = pd.DataFrame(
        {who: per_seed(runs, f"{who}_return", LAST) for who in ("teacher", "student")}
    )  # one row per run, the two agents aligned
    teacher, student = (finals.teacher > 0).to_numpy(), (finals.student > 0).to_numpy()
    return {
        "runs": len(teacher),
        "teachers": int(teacher.sum()),
        "followed": int((teacher & student).sum()),
        "alone": int((~teacher & student).sum()),
    }


def final_table(runs: pd.DataFrame, column: str) -> pd.DataFrame:
    """The grid as a table: mean final ``column`` per cell (rows eta0_T, columns eta0_S)."""
    return final_returns(runs, column)["mean"].astype(float).unstack("eta0_student")


def goal_table(runs: pd.DataFrame, column: str = "teacher_return") -> pd.DataFrame:
    """Per cell, how many seeds earned the goal at all (final ``column`` above 0)."""
    if runs.empty:
        return pd.DataFrame()
    return goal_shares(runs, column)["reached"].unstack("eta0_student")


def pooled(runs: pd.DataFrame, by: str = "eta0_student") -> pd.DataFrame:
    """Every run of the grid grouped by one weight (``by``), pooling the other:
    per value, the number of runs, how many Teachers earned the goal (final
    return above 0), and the mean ± std of the final Teacher and Student
    returns. Pooling trades the other weight's effect for more seeds."""
    checks.one_of("by", by, ("eta0_teacher", "eta0_student"))
    if runs.empty:
        return pd.DataFrame()
    teacher, student = _per_run(runs, "teacher_return"), _per_run(runs, "student_return")
    both = teacher.assign(student=student.value.to_numpy(), teacher=teacher.value)
    groups = both.groupby(by)
    return pd.DataFrame({
        "runs": groups.size(),
        "Teachers at the goal": groups.teacher.apply(lambda v: int((v > 0).sum())),
        "Teacher": groups.teacher.mean().round(1).astype(str) + " ± "
        + groups.teacher.std().round(1).astype(str),
        "Student": groups.student.mean().round(1).astype(str) + " ± "
        + groups.student.std().round(1).astype(str),
    })  # fmt: skip


def along_student_weight(
    runs: pd.DataFrame, experiment: str, column: str = "student_return"
) -> pd.DataFrame:
    """At the paper's eta0_T, each nonzero eta0_S against eta0_S = 0 (the
    surprise maximiser): mean ± std per arm, the difference with its bootstrap
    95 % interval and Welch's p (:func:`surprise_lib.analysis.verdicts.compare`)."""
    etas_t, etas_s = eta_grid_values(experiment)
    per_run = _per_run(runs[runs.eta0_teacher == etas_t[2]], column) if len(runs) else None
    rows = []
    for s in etas_s[1:]:
        if per_run is None:
            break
        a, b = per_run[per_run.eta0_student == s].value, per_run[per_run.eta0_student == 0].value
        if len(a) < 2 or len(b) < 2:
            continue
        c = compare(a, b)
        rows.append({"eta0_S": s, "arm": f"{c.mean_a:.1f} ± {c.std_a:.1f}",
                     "eta0_S = 0": f"{c.mean_b:.1f} ± {c.std_b:.1f}",
                     "difference": round(c.difference, 1), "95 % interval":
                     f"[{c.low:.1f}, {c.high:.1f}]", "p (Welch)": round(c.p_value, 2)})  # fmt: skip
    return pd.DataFrame(rows)


def _heat_map(ax, finals: pd.DataFrame, experiment: str, cell, title: str, cmap: str) -> None:
    etas_t, etas_s = eta_grid_values(experiment)
    grid = np.full((len(etas_t), len(etas_s)), np.nan)
    for (t, s), row in finals["mean"].items():
        if t in etas_t and s in etas_s:
            grid[etas_t.index(t), etas_s.index(s)] = row
    top = best_return(experiment)
    ax.set_facecolor("0.92")  # cells not run yet
    ax.imshow(grid, cmap=cmap, origin="lower", aspect="auto", vmin=0.0, vmax=top)
    excluded = differs_from_paper(finals, experiment)
    for (i, j), value in np.ndenumerate(grid):
        colour = "white" if value > 0.6 * top else "black"
        if np.isnan(value):
            ax.text(j, i, "not run", ha="center", va="center", fontsize=_TEXT_PT, color="0.4")
            continue
        key = (etas_t[i], etas_s[j])
        star = "*" if excluded.get(key, False) else ""
        ax.text(j, i + 0.12, f"{value:.0f}{star}", ha="center", va="center",
                fontsize=_TEXT_PT, color=colour, weight="bold")  # fmt: skip
        low, high = finals.loc[key, ["low", "high"]]
        if np.isfinite(low) and high > low:  # no interval for one seed or no spread
            ax.text(j, i - 0.25, f"{max(low, 0):.0f}–{min(high, top):.0f}", ha="center",
                    va="center", fontsize=_SMALL_PT, color=colour)  # fmt: skip
    i, j = etas_t.index(cell[0]), etas_s.index(cell[1])
    ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, ec="black", lw=2.5))
    paper = ETA_MULTIPLIERS.index(1.0)  # the paper's weights: a dashed inner outline
    corner = (paper - 0.38, paper - 0.38)
    ax.add_patch(Rectangle(corner, 0.76, 0.76, fill=False, ls="--", ec="0.2", lw=1.2))
    ax.set_xticks(range(len(etas_s)), [f"{v:g}" for v in etas_s], fontsize=_TEXT_PT)
    ax.set_yticks(range(len(etas_t)), [f"{v:g}" for v in etas_t], fontsize=_TEXT_PT)
    ax.set(xlabel="η0_S (Student's surprise weight)", ylabel="η0_T (Teacher's surprise weight)")
    ax.set_title(title)
    ax.grid(False)


_KEY = "solid: shown cell; dashed: paper's\n*: differs from the paper's cell (95 %)"


def _seeds_text(seeds: pd.Series) -> str:
    """'3 seeds a cell', '3–10 seeds a cell' or 'no runs yet'."""
    if seeds.empty:
        return "no runs yet"
    low, high = int(seeds.min()), int(seeds.max())
    many = f"{low}" if low == high else f"{low}–{high}"
    return f"{many} seed{'s' if high > 1 else ''} a cell"


def best_return(experiment: str) -> float:
    """The best return of a task's episode (MountainCar's flag is worth 100; a
    cart-pole earns 1 per upright step), the heat maps' upper colour limit."""
    return 100.0 if EXPERIMENTS[experiment].env_id == MOUNTAINCAR else float(EPISODE_STEPS)


def cell_figure(
    runs: pd.DataFrame,
    experiment: str,
    cell: tuple[float, float],
    finals: dict[str, pd.DataFrame] | None = None,
) -> plt.Figure:
    """One grid cell: its Teacher and Student learning curves (mean ± standard
    error over seeds), beside heat maps of the final Student and Teacher
    returns over the whole grid with ``cell`` (eta0_T, eta0_S) outlined.

    ``finals`` (:func:`final_returns` of ``runs`` by column) saves recomputing
    them when drawing every cell of one grid."""
    etas_t, etas_s = eta_grid_values(experiment)
    if cell[0] not in etas_t or cell[1] not in etas_s:
        raise ValueError(
            f"cell {cell} is not on {experiment}'s grid (eta0_T in {etas_t}, eta0_S in {etas_s})"
        )
    finals = finals or {c: final_returns(runs, c) for c in ("student_return", "teacher_return")}
    fig = plt.figure(figsize=_FIGSIZE)
    spec = fig.add_gridspec(2, 2, height_ratios=(1.0, 1.15))
    axes = [fig.add_subplot(spec[0, :]), fig.add_subplot(spec[1, 0]), fig.add_subplot(spec[1, 1])]
    rows = runs[(runs.eta0_teacher == cell[0]) & (runs.eta0_student == cell[1])]
    if rows.empty:
        axes[0].text(0.5, 0.5, "not run yet", ha="center", va="center", transform=axes[0].transAxes)
        axes[0].set_title(f"η0_T = {cell[0]:g}, η0_S = {cell[1]:g}")
    else:
        plots.learning_curves(
            rows,
            group=None,
            ax=axes[0],
            labels={"teacher_return": "Teacher", "student_return": "Student"},
            title=f"η0_T = {cell[0]:g}, η0_S = {cell[1]:g} ({rows.seed.nunique()} seeds)",
        )
        axes[0].set_ylim(-0.05 * best_return(experiment), 1.05 * best_return(experiment))
    for ax, column, who, cmap in (
        (axes[1], "student_return", "Student", "Reds"),
        (axes[2], "teacher_return", "Teacher", "Blues"),
    ):
        title = f"{who}'s final return, {_seeds_text(finals[column].seeds)}\n" + _KEY
        _heat_map(ax, finals[column], experiment, cell, title, cmap)
    fig.tight_layout()
    return fig


def png(fig: plt.Figure, dpi: int = _DPI, colors: int | None = 128) -> bytes:
    """The figure as PNG bytes (and closed), for an image widget.

    The PNG names its smallest text (``Smallest text``, as
    :func:`surprise_lib.chapters.figure_text.png` does), so that a page can tell how
    large that text appears.

    With ``colors`` (2 to 256) the image is reduced to a palette of that many
    colours (median cut), which makes a plot about a third of the size with no
    visible change: the grid explorer embeds 50 of them in its page. ``None``
    keeps full colour.
    """
    if colors is not None and not (checks.is_integer(colors) and 2 <= colors <= 256):
        raise ValueError(f"colors must be an integer from 2 to 256 or None; got {colors!r}")
    field = figure_text.smallest_field(fig, dpi)
    metadata = {} if field is None else {"Smallest text": field}
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi, metadata=metadata)
    plt.close(fig)
    if colors is None:
        return buffer.getvalue()
    buffer.seek(0)
    with Image.open(buffer) as image:
        palette = image.convert("RGB").quantize(colors=colors, method=Image.Quantize.MEDIANCUT)
    info = PngImagePlugin.PngInfo()
    for key, value in metadata.items():
        info.add_text(key, value)
    out = io.BytesIO()
    palette.save(out, format="png", pnginfo=info)
    return out.getvalue()
