"""The figures that recur through the book, in one style.

Every chapter starts with::

    from surprise_lib.chapters import plots

    plots.style()

and then draws with the colours and functions below, so the Teacher is the
same blue and the Student the same red on every page:

- :data:`METHOD_NAMES` and :data:`METHOD_COLOURS`: one name and one colour
  per method on every page (Okabe and Ito's colour-blind-safe palette), and
  :data:`COLUMN_NAMES`, the words for the history's columns;
- :func:`learning_curves`: returns (or any column) against epochs, the mean
  over seeds as a line and a band that fits the quantity (a standard error
  or quantiles, clipped to the quantity's range; a Wilson interval for a
  success rate; the old mean ± std on request; see :mod:`surprise_lib.chapters.bands`);
- :func:`phase_portrait`: MountainCar states in the (position, velocity)
  plane, coloured by the force applied there (or by any other value);
- :func:`state_map` and :func:`surprise_map`: a value over a grid of
  MountainCar states (:func:`mountaincar_grid`), such as a surprise or a mean
  action.

Each function draws into ``ax`` when given one (else into a new figure) and
returns the Axes, so a chapter can add to the picture.

:func:`caption` gives a figure the caption the book prints beneath it, which
says what to see in it (:func:`surprise_lib.chapters.figure_text.caption`). A page
scales a figure down to its text column, and no text may then appear smaller
than :data:`~surprise_lib.chapters.figure_text.LEGIBLE_PX` (9 px): at the default
10 pt a figure is at most about 10 inches wide, or its cell is tagged
``full-width`` (:mod:`surprise_lib.chapters.figure_text` gives the sums).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple

import matplotlib as mpl
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.colors import LogNorm, Normalize

from surprise_lib.chapters import figure_text

# mean_std is named here too: the chapters call plots.mean_std.
from surprise_lib.chapters.bands import BAND_WORDS, BANDS, band, mean_std, smooth_runs

# The chapters call plots.caption too: a figure's caption in the book, saying
# what to see in it, that the image does not draw.
from surprise_lib.chapters.figure_text import caption
from surprise_lib.core import checks

__all__ = [
    "COLUMN_NAMES",
    "GOAL",
    "METHOD_COLOURS",
    "METHOD_NAMES",
    "OTHERS",
    "PLAIN",
    "POSITION",
    "STUDENT",
    "TEACHER",
    "VELOCITY",
    "caption",
    "column_name",
    "learning_curves",
    "mean_std",
    "method_name",
    "mountaincar_grid",
    "phase_portrait",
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

#: The one name of each method (``TeachingConfig.method``) in every figure and table.
METHOD_NAMES = {
    "ours": "balancing Teacher",
    "surprise": "surprise maximisation",
    "trpo": "TRPO",
    "ppo": "PPO",
}
#: The one colour of each method in every figure: Okabe and Ito's palette,
#: told apart with any of the common colour-vision deficiencies.
METHOD_COLOURS = {
    "ours": "#0072B2",  # blue
    "surprise": "#E69F00",  # orange
    "trpo": "#009E73",  # bluish green
    "ppo": "#CC79A7",  # reddish purple
}
#: Words for the history's columns (legends and axis labels never show raw names).
COLUMN_NAMES = {
    "teacher_return": "Teacher's return",
    "student_return": "Student's return",
    "teacher_success_rate": "Teacher's episodes at the goal",
    "student_success_rate": "Student's episodes at the goal",
    "teacher_surprise": "Teacher surprise",
    "student_surprise": "Student surprise",
    "eta_teacher": "η_T",
    "eta_student": "η_S",
    "intrinsic_reward": "intrinsic reward",
    "teacher_mean_abs_action": "Teacher's mean |force|",
    "bc_loss": "cloning loss",
    "epoch": "epoch",
}
#: The agents' line styles when one figure shows both.
AGENT_LINESTYLES = {"teacher": "-", "student": "--"}

#: MountainCar's state space and its flag (gymnasium's limits).
POSITION = (-1.2, 0.6)
VELOCITY = (-0.07, 0.07)
GOAL = 0.45

_RC = {
    "figure.dpi": 90,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.titlesize": "medium",
    "legend.fontsize": 10,
    "legend.framealpha": 0.8,
}
_LINESTYLES = ("-", "--", ":", "-.")


def style() -> None:
    """Set the book's matplotlib defaults; figures shown carry their words too."""
    mpl.rcParams.update(_RC)
    figure_text.install()


def _axes(ax: Axes | None, figsize: tuple[float, float] = (6.5, 3.6)) -> Axes:
    return ax if ax is not None else plt.subplots(figsize=figsize)[1]


def method_name(method: str) -> str:
    """The book's name of ``method`` (:data:`METHOD_NAMES`), else ``method`` itself."""
    return METHOD_NAMES.get(method, method)


def column_name(column: str) -> str:
    """Words for a history column (:data:`COLUMN_NAMES`), else the name with spaces."""
    return COLUMN_NAMES.get(column, column.replace("_", " "))


def _default_colour(column: str) -> str | None:
    if column.startswith("teacher"):
        return TEACHER
    if column.startswith("student"):
        return STUDENT
    return None


def _agent_linestyle(column: str, index: int) -> str:
    agent = column.split("_")[0]
    return AGENT_LINESTYLES.get(agent, _LINESTYLES[index % len(_LINESTYLES)])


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
    title: str | None = None,
    xlabel: str | None = None,
    ylabel: str = "mean episode return",
    smooth: int = 1,
    band_kind: str = "sem",
    limits: tuple[float | None, float | None] | None = None,
) -> Axes:
    """Curves of ``y`` against ``x`` from a long table with one row per seed and ``x``.

    Args:
        data: e.g. columns ``epoch, seed, method, teacher_return, student_return``;
            the rows of one ``group`` value and one ``x`` (one per seed) are
            summarised by :func:`~surprise_lib.chapters.bands.band` (``band_kind``, ``limits``).
        y: the column(s) to draw.
        group: the column that tells the curves apart (None: one curve per
            column). Grouped by ``method``, each method has its colour
            (:data:`METHOD_COLOURS`) and name (:data:`METHOD_NAMES`) and, with
            several columns, the Teacher's curve is solid and the Student's
            dashed; ungrouped, a ``teacher_*`` column is Teacher blue and a
            ``student_*`` one Student red.
        colours, linestyles, labels: by group value or column name, overriding
            the defaults; with several columns a curve's label is
            ``"<group label>, <column label>"``, the column in words
            (:data:`COLUMN_NAMES`).
        title: default: the band's meaning, e.g. "mean ± standard error over seeds".
        smooth: each run's curve is first replaced by its trailing moving
            average over this many rows (fewer at the start), then averaged
            over seeds (:func:`~surprise_lib.chapters.bands.smooth_runs` says what a
            run is). 1: no smoothing.
    """
    ax = _axes(ax)
    columns = [y] if isinstance(y, str) else list(y)
    smooth = checks.integer("smooth", smooth, minimum=1)
    band_kind = checks.one_of("band_kind", band_kind, BANDS)
    if smooth > 1:
        data = smooth_runs(data, columns, smooth, x=x, group=group)
    groups = [(None, data)] if group is None else list(data.groupby(group, sort=False))
    how = _Choices(
        colours or {}, linestyles or {}, labels or {}, group == "method", len(columns) > 1
    )
    for g, (name, rows) in enumerate(groups):
        for c, column in enumerate(columns):
            # A column no seed of this group has would draw an empty line.
            if rows[column].notna().any():
                stats = band(rows, column, x, band_kind, limits)
                _draw_band(ax, stats, band_kind != "none", *_curve_look(how, name, column, g, c))
    title = f"Learning curves ({BAND_WORDS[band_kind]})" if title is None else title
    ax.set(title=title, xlabel=xlabel or column_name(x), ylabel=ylabel)
    ax.legend()
    return ax


def _draw_band(
    ax: Axes, stats: pd.DataFrame, shaded: bool, colour: str, ls: str, label: str
) -> None:
    """A :func:`~surprise_lib.chapters.bands.band` table's centre line, and its band shaded."""
    ax.plot(stats.index, stats["centre"], color=colour, ls=ls, lw=2, label=label)
    if shaded:
        ax.fill_between(stats.index, stats["low"], stats["high"], color=colour, alpha=0.15, lw=0)


class _Choices(NamedTuple):
    """The caller's colours, line styles and labels (by group value or column
    name) for :func:`learning_curves`, and the shape of its figure."""

    colours: Mapping[str, str]
    linestyles: Mapping[str, str]
    labels: Mapping[str, str]
    by_method: bool  # grouped by method: each method has its colour and name
    several: bool  # more than one column per group


def _curve_look(
    how: _Choices, name: str | None, column: str, g: int, c: int
) -> tuple[str, str, str]:
    """The colour, line style and label of the curve of ``column`` in group
    ``name`` (the ``g``-th group, the ``c``-th column): the caller's choices
    first, then the method's colour, then the agent's, then a spare one."""
    key = column if name is None else name
    group_colour = METHOD_COLOURS.get(name) if how.by_method else None
    if how.several:
        colour = how.colours.get(key) or group_colour or how.colours.get(column)
        colour = colour or _default_colour(column) or OTHERS[c % len(OTHERS)]
        # Within a method's colour the agent tells its curves apart.
        fallback = _agent_linestyle(column, c) if group_colour else _LINESTYLES[g % 4]
        ls = how.linestyles.get(key, how.linestyles.get(column, fallback))
    else:
        colour = how.colours.get(key) or group_colour or _default_colour(column)
        colour = colour or OTHERS[g % len(OTHERS)]
        ls = how.linestyles.get(key, "-")
    column_label = how.labels.get(column, column_name(column))
    if name is None:
        return colour, ls, column_label
    group_label = how.labels.get(name, method_name(name) if how.by_method else name)
    return colour, ls, f"{group_label}, {column_label}" if how.several else group_label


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
