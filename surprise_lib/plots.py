"""The figures that recur through the book, in one style.

Every chapter starts with::

    from surprise_lib import plots

    plots.style()
    QUICK = plots.quick()

and then draws with the colours and functions below, so the Teacher is the
same blue and the Student the same red on every page:

- :func:`learning_curves`: returns (or any column) against epochs, the mean
  over seeds as a line and mean ± one standard deviation shaded;
- :func:`phase_portrait`: MountainCar states in the (position, velocity)
  plane, coloured by the force applied there (or by any other value);
- :func:`state_map` and :func:`surprise_map`: a value over a grid of
  MountainCar states (:func:`mountaincar_grid`), such as a surprise or a mean
  action.

Each function draws into ``ax`` when given one (else into a new figure) and
returns the Axes, so a chapter can add to the picture.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import matplotlib as mpl
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.colors import LogNorm, Normalize

from surprise_lib import checks

__all__ = [
    "GOAL",
    "OTHERS",
    "PLAIN",
    "POSITION",
    "STUDENT",
    "TEACHER",
    "VELOCITY",
    "learning_curves",
    "mean_std",
    "mountaincar_grid",
    "phase_portrait",
    "quick",
    "state_map",
    "style",
    "surprise_map",
]

#: The Teacher's colour on every page.
TEACHER = "#1f77b4"
#: The Student's colour on every page.
STUDENT = "#d62728"
#: A learner trained on the extrinsic reward alone (plain TRPO or PPO).
PLAIN = "0.45"
#: Colours for further curves in one figure, none of them the Teacher's or Student's.
OTHERS = ("#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf", "#e377c2")

#: MountainCar's state space and its flag (gymnasium's limits).
POSITION = (-1.2, 0.6)
VELOCITY = (-0.07, 0.07)
GOAL = 0.45

_RC = {
    "figure.dpi": 90,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.titlesize": "medium",
    "legend.fontsize": "small",
    "legend.framealpha": 0.8,
}
_LINESTYLES = ("-", "--", ":", "-.")


def style() -> None:
    """Set the book's matplotlib defaults (dpi, a light grid, title and legend sizes)."""
    mpl.rcParams.update(_RC)


def quick() -> bool:
    """Whether the chapters run in their quick mode, as the tests and CI do.

    True when the environment variable ``SURPRISE_QUICK`` is set to anything
    but ``""``, ``"0"`` or ``"false"``: fewer epochs and steps, so the numbers
    differ from the full-mode ones that the prose quotes.
    """
    return os.environ.get("SURPRISE_QUICK", "").strip().lower() not in ("", "0", "false")


def _axes(ax: Axes | None, figsize: tuple[float, float] = (6.5, 3.6)) -> Axes:
    return ax if ax is not None else plt.subplots(figsize=figsize)[1]


def mean_std(data: pd.DataFrame, y: str, x: str = "epoch") -> pd.DataFrame:
    """Mean and standard deviation of ``y`` over the rows sharing each ``x``.

    The table that :func:`learning_curves` draws: index ``x``, columns
    ``mean``, ``std`` (pandas' sample standard deviation, 0 where a single
    seed is present) and ``n``, the number of non-missing values.
    """
    stats = data.groupby(x)[y].agg(["mean", "std", "count"])
    return stats.rename(columns={"count": "n"}).fillna({"std": 0.0})


def _default_colour(column: str) -> str | None:
    if column.startswith("teacher"):
        return TEACHER
    if column.startswith("student"):
        return STUDENT
    return None


def learning_curves(
    data: pd.DataFrame,
    y: str | Sequence[str] = ("teacher_return", "student_return"),
    *,
    x: str = "epoch",
    group: str | None = "method",
    ax: Axes | None = None,
    colours: Mapping[str, str] | None = None,
    linestyles: Mapping[str, str] | None = None,
    labels: Mapping[str, str] | None = None,
    title: str = "Learning curves (shaded: mean ± std over seeds)",
    xlabel: str | None = None,
    ylabel: str = "mean episode return",
    smooth: int = 1,
) -> Axes:
    """Curves of ``y`` against ``x`` from a long table with one row per seed and ``x``.

    Args:
        data: e.g. columns ``epoch, seed, method, teacher_return, student_return``;
            the rows of one ``group`` value and one ``x`` (one per seed) are
            averaged, and mean ± std is shaded.
        y: the column(s) to draw. With several, each column keeps its colour
            (Teacher blue for ``teacher_*``, Student red for ``student_*``) and
            the groups differ by line style; with one, each group gets a colour.
        group: the column that tells the curves apart (None: one curve per column).
        colours, linestyles, labels: by group value or column name, overriding
            the defaults; with several columns a curve's label is
            ``"<group label>: <column label>"``.
        smooth: each run's curve is first replaced by its trailing moving
            average over this many rows (fewer at the start), then averaged
            over seeds; a run is a distinct value of whichever of ``run``,
            ``experiment``, ``method``, ``variant`` and ``seed`` the table has
            (and of ``group``). 1: no smoothing.
    """
    ax = _axes(ax)
    columns = [y] if isinstance(y, str) else list(y)
    smooth = checks.integer("smooth", smooth, minimum=1)
    if smooth > 1:
        keys = ("run", "experiment", "method", "variant", "seed", group)
        runs = list(dict.fromkeys(k for k in keys if k is not None and k in data))
        data = data.reset_index(drop=True)  # the rows keep their order, hence the groups'
        ordered = data.sort_values([*runs, x])
        window = ordered.groupby(runs, sort=False)[columns].rolling(smooth, min_periods=1)
        means = window.mean()
        for c in columns:
            data.loc[ordered.index, c] = means[c].to_numpy()
    groups = [(None, data)] if group is None else list(data.groupby(group, sort=False))
    colours, linestyles, labels = dict(colours or {}), dict(linestyles or {}), dict(labels or {})
    for g, (name, rows) in enumerate(groups):
        for c, column in enumerate(columns):
            key = column if name is None else name
            if len(columns) > 1:
                colour = colours.get(column) or _default_colour(column) or OTHERS[c % len(OTHERS)]
                ls = linestyles.get(key, _LINESTYLES[g % len(_LINESTYLES)])
            else:
                colour = colours.get(key) or _default_colour(column) or OTHERS[g % len(OTHERS)]
                ls = linestyles.get(key, "-")
            if len(columns) == 1 or name is None:
                label = labels.get(key, key)
            else:
                label = f"{labels.get(name, name)}: {labels.get(column, column)}"
            stats = mean_std(rows, column, x)
            ax.plot(stats.index, stats["mean"], color=colour, ls=ls, lw=2, label=label)
            low, high = stats["mean"] - stats["std"], stats["mean"] + stats["std"]
            ax.fill_between(stats.index, low, high, color=colour, alpha=0.15, lw=0)
    ax.set(title=title, xlabel=xlabel or x.replace("_", " "), ylabel=ylabel)
    ax.legend()
    return ax


def _state_axes(ax: Axes, title: str | None, goal: bool) -> None:
    if goal:
        ax.axvline(GOAL, color="k", ls="--", lw=1, label="flag")
    ax.set(
        xlim=POSITION,
        ylim=VELOCITY,
        xlabel="position $x$",
        ylabel="velocity $v$ (position units per step)",
    )
    if title is not None:
        ax.set_title(title)


def phase_portrait(
    obs: np.ndarray,
    values: np.ndarray | None = None,
    *,
    ax: Axes | None = None,
    label: str = "force",
    cmap: str = "PuOr",
    norm: Normalize | None = None,
    title: str | None = "MountainCar states, coloured by force",
    colorbar: bool = True,
    goal: bool = True,
    legend: str | None = None,
    s: float = 3.0,
    colour: str = TEACHER,
) -> Axes:
    """MountainCar states ``obs`` (N, 2) in the (position, velocity) plane.

    Coloured by ``values`` (N,), by default a force on a symmetric scale from
    ``-max|f|`` to ``+max|f|`` (``cmap`` PuOr); with ``values=None`` all points
    take ``colour``. ``label`` names the colour bar, ``legend`` the points. The
    axes span the whole state space; ``goal`` draws the flag.
    """
    ax = _axes(ax, (6.5, 4.0))
    obs = np.asarray(obs)
    if values is None:
        ax.scatter(obs[:, 0], obs[:, 1], s=s, color=colour, alpha=0.5, label=legend, lw=0)
    else:
        values = np.asarray(values)
        if norm is None:
            top = float(np.nanmax(np.abs(values))) or 1.0
            norm = Normalize(-top, top)
        points = ax.scatter(
            obs[:, 0], obs[:, 1], c=values, s=s, cmap=cmap, norm=norm, label=legend, lw=0
        )
        if colorbar:
            ax.figure.colorbar(points, ax=ax, label=label)
    _state_axes(ax, title, goal)
    ax.legend(loc="lower right", markerscale=3)
    return ax


def mountaincar_grid(n: int = 60) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An ``n`` x ``n`` grid over MountainCar's state space.

    Returns ``X, V`` (n, n) from :func:`numpy.meshgrid` and ``grid`` (n*n, 2)
    float32, the same states as rows (``values.reshape(X.shape)`` maps back).
    """
    X, V = np.meshgrid(np.linspace(*POSITION, n), np.linspace(*VELOCITY, n))
    return X, V, np.stack([X.ravel(), V.ravel()], axis=1).astype(np.float32)


def state_map(
    X: np.ndarray,
    V: np.ndarray,
    values: np.ndarray,
    *,
    ax: Axes | None = None,
    label: str = "value",
    cmap: str = "viridis",
    norm: Normalize | None = None,
    title: str | None = None,
    seen: np.ndarray | None = None,
    colorbar: bool = True,
    goal: bool = True,
) -> Axes:
    """A value over a grid of MountainCar states (``X, V, values`` all (n, n)).

    ``seen`` (M, 2), if given, is drawn on top as small black dots (e.g. the
    states a model was trained on); ``label`` names the colour bar.
    """
    ax = _axes(ax, (6.5, 4.0))
    mesh = ax.pcolormesh(X, V, values.reshape(X.shape), cmap=cmap, norm=norm, shading="auto")
    if seen is not None:
        ax.scatter(seen[:, 0], seen[:, 1], s=1, color="k", alpha=0.3, label="seen states")
    if colorbar:
        ax.figure.colorbar(mesh, ax=ax, label=label)
    _state_axes(ax, title, goal)
    ax.legend(loc="lower right", markerscale=4)
    return ax


def surprise_map(
    X: np.ndarray,
    V: np.ndarray,
    values: np.ndarray,
    *,
    ax: Axes | None = None,
    label: str = "surprise (nats, log scale)",
    cmap: str = "Reds",
    norm: Normalize | None = None,
    title: str | None = "Surprise over the state space",
    seen: np.ndarray | None = None,
    colorbar: bool = True,
) -> Axes:
    """:func:`state_map` for a surprise: by default a logarithmic colour scale
    from the 1st percentile (at least 1e-3) to the largest value; values below
    its bottom are shown at the bottom colour."""
    values = np.asarray(values, dtype=float)
    if norm is None:
        low = max(float(np.percentile(values, 1)), 1e-3)
        norm = LogNorm(low, max(float(values.max()), 10 * low))
    if isinstance(norm, LogNorm):
        values = np.maximum(values, norm.vmin)
    return state_map(
        X, V, values, ax=ax, label=label, cmap=cmap, norm=norm, title=title, seen=seen,
        colorbar=colorbar,
    )  # fmt: skip
