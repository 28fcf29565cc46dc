"""Sliders for the two surprise weights (chapter 11).

Two controls, both ipywidgets:

* :func:`grid_explorer` needs no kernel. Every cell of the eta grid is drawn
  once, when the notebook runs, into an image; the images sit in nested
  :class:`ipywidgets.Stack` s (experiment, then eta0_T, then eta0_S) whose
  ``selected_index`` is linked in the browser (:func:`ipywidgets.jslink`) to
  a selector and two sliders. The widget state is saved in the notebook, so
  the static book shows the same sliders, and moving one swaps an image that
  is already in the page.
* :func:`live_control` needs a kernel (JupyterLab): any weights, any Student,
  a short run trained there and then, its curves redrawn after every epoch
  beside the grid's nearest cell. :func:`live_config` refuses a run of more
  than :data:`LIVE_MAX_STEPS` Teacher steps in all (epochs x steps per epoch x
  seeds), a size, not a time, so that the same request is allowed on every
  machine; :func:`live_run` is the callback, usable (and tested) without any
  widget.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any

import ipywidgets as w
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from surprise_lib.chapters import plots
from surprise_lib.chapters.eta_grid import (
    GRIDS,
    LAST,
    best_return,
    book_grid,
    cell_figure,
    final_returns,
    goal_shares,
    grid_runs,
    png,
)
from surprise_lib.core import checks
from surprise_lib.core.stats import mean_half_width
from surprise_lib.engine.config import TeachingConfig
from surprise_lib.engine.loop import BatchLoop
from surprise_lib.engine.training import train
from surprise_lib.envs import EXPERIMENTS, MOUNTAINCAR
from surprise_lib.experiments.sweeps import ETA_GRID_EXPERIMENTS, ETA_MULTIPLIERS, eta_grid_values

__all__ = ["LIVE_MAX_STEPS", "grid_explorer", "live_config", "live_control", "live_run"]

#: The most Teacher environment steps a live run may take, over all its seeds
#: (epochs x batch_size x seeds): 40 MountainCar epochs of 1000 steps for each
#: of three seeds, or 24 HalfCheetah epochs of 5000 steps for one. It bounds
#: the run's size rather than its time, so a request allowed on one machine is
#: allowed on every other.
LIVE_MAX_STEPS = 120_000


def _number(x: float) -> str:
    """One decimal, with a true minus sign."""
    return f"{x:.1f}".replace("-", "\u2212")


def _interval(row: pd.Series) -> str:
    """'42.0 (95 % interval 0.0 to 131.0)', or the mean alone for one seed or no
    spread. The interval is clipped at 0, the least return of the sparse tasks."""
    if not np.isfinite(row["low"]) or row["high"] <= row["low"]:
        return _number(row["mean"])
    low = max(0.0, row["low"])
    return f"{_number(row['mean'])} (95 % interval {_number(low)} to {_number(row['high'])})"


def _caption(finals: dict[str, pd.DataFrame], experiment: str, cell: tuple[float, float]) -> str:
    """The cell's final returns with their intervals and its number of seeds;
    on MountainCar also the share of Teachers at the flag, with its Wilson interval."""
    student, teacher = finals["student_return"], finals["teacher_return"]
    head = f"<b>{experiment}</b>: η0_T = {cell[0]:g}, η0_S = {cell[1]:g}"
    if cell not in student.index:
        return f"{head}: not run yet"
    s, t = student.loc[cell], teacher.loc[cell]
    seeds = int(s["seeds"])
    text = (
        f"{head}, {seeds} seed{'s' if seeds > 1 else ''}: final return of the Student "
        f"{_interval(s)}, of the Teacher {_interval(t)}"
    )
    goal = finals.get("goal")
    if goal is not None and cell in goal.index:
        g = goal.loc[cell]
        text += (
            f"; Teachers at the flag {int(g['reached'])} of {int(g['seeds'])} "
            f"({100 * g['low']:.0f} to {100 * g['high']:.0f} %, Wilson 95 %)"
        )
    return text


def _experiment_panel(runs: pd.DataFrame, experiment: str) -> w.VBox:
    etas_t, etas_s = eta_grid_values(experiment)
    start = (ETA_MULTIPLIERS.index(1.0),) * 2  # the paper's cell
    finals = {c: final_returns(runs, c) for c in ("student_return", "teacher_return")}
    if EXPERIMENTS[experiment].env_id == MOUNTAINCAR:
        finals["goal"] = goal_shares(runs)
    # The labels are maths, typeset by MathJax in the book and in JupyterLab.
    slider_t, slider_s = (
        w.SelectionSlider(
            options=[(f"{v:g}", v) for v in etas],
            index=index,
            description=label,
            continuous_update=True,
        )
        for etas, index, label in (
            (etas_t, start[0], r"\(\eta_{0,T}\)"),
            (etas_s, start[1], r"\(\eta_{0,S}\)"),
        )
    )
    rows = []
    for t in etas_t:
        cells = [
            w.VBox([w.HTML(_caption(finals, experiment, (t, s))),
                    w.Image(value=png(cell_figure(runs, experiment, (t, s), finals)),
                            format="png")])
            for s in etas_s
        ]  # fmt: skip
        row = w.Stack(cells, selected_index=start[1])
        w.jslink((slider_s, "index"), (row, "selected_index"))
        rows.append(row)
    column = w.Stack(rows, selected_index=start[0])
    w.jslink((slider_t, "index"), (column, "selected_index"))
    return w.VBox([w.HBox([slider_t, slider_s]), column])


def grid_explorer(
    root: str | os.PathLike,
    experiments: tuple[str, ...] = ETA_GRID_EXPERIMENTS,
    grid: str | None = None,
) -> w.VBox:
    """Sliders over one eta grid's runs (:data:`~surprise_lib.chapters.eta_grid.GRIDS`;
    ``None``: the one chapter 11 reads, :func:`~surprise_lib.chapters.eta_grid.book_grid`)
    under ``root`` that work without a kernel.

    A selector picks the experiment; the sliders snap to its grid's values
    and start at the paper's cell. Each cell shows its learning curves and
    the grid's heat maps with the cell outlined
    (:func:`~surprise_lib.chapters.eta_grid.cell_figure`).
    """
    grid = book_grid(root) if grid is None else grid
    panels = [_experiment_panel(grid_runs(root, e, grid), e) for e in experiments]
    chooser = w.Dropdown(options=list(experiments), index=0, description="experiment")
    stack = w.Stack(panels, selected_index=0)
    w.jslink((chooser, "index"), (stack, "selected_index"))
    return w.VBox([chooser, stack])


def live_config(
    experiment: str,
    eta0_teacher: float,
    eta0_student: float,
    epochs: int,
    student_env_kwargs: Mapping[str, Any] | None = None,
    seed: int = 0,
    seeds: int = 1,
    max_steps: int = LIVE_MAX_STEPS,
) -> TeachingConfig:
    """The configuration of a live run (``ours``; the paper's other settings).

    ``student_env_kwargs`` replaces the experiment's Student (e.g.
    ``{"x_limit": 1.8}`` on Cart-Pole). Bad weights, epochs or keyword
    arguments raise the library's own ``ValueError``; so does a run of more
    than ``max_steps`` Teacher steps over all its seeds, with the most epochs
    allowed. ``seeds`` is how many seeds :func:`live_run` will train beside
    each other in one batch.
    """
    changes: dict[str, Any] = {"experiment": experiment, "method": "ours", "seed": seed,
                               "eta0_teacher": eta0_teacher, "eta0_student": eta0_student,
                               "epochs": epochs}  # fmt: skip
    if student_env_kwargs is not None:
        changes["student_env_kwargs"] = dict(student_env_kwargs)
    cfg = TeachingConfig.from_dict(changes)
    seeds = checks.integer("seeds", seeds)
    steps = cfg.epochs * cfg.batch_size * seeds
    if steps > checks.integer("max_steps", max_steps):
        most = max_steps // (cfg.batch_size * seeds)
        allowed = (
            f"at most {most} epochs with {seeds} seed{'s' * (seeds > 1)}" if most else "fewer seeds"
        )
        raise ValueError(
            f"{epochs} epochs of {cfg.batch_size} {experiment} steps for {seeds} "
            f"seed{'s' * (seeds > 1)} is {steps:,} Teacher steps; the live control "
            f"trains at most {max_steps:,} ({allowed}). Longer runs: "
            f"`surprise-lib run` in a terminal."
        )
    return cfg


def live_run(
    cfg: TeachingConfig,
    on_epoch: Callable[[pd.DataFrame], None] | None = None,
    seeds: int = 1,
) -> pd.DataFrame:
    """Train ``cfg`` with seeds ``cfg.seed`` .. ``cfg.seed + seeds - 1`` as one batch
    (:func:`surprise_lib.engine.teaching.run_batch`) and return their histories as one
    table with a ``seed`` column; ``on_epoch`` gets that table so far after
    every epoch."""
    seeds = checks.integer("seeds", seeds)
    loop = BatchLoop([replace(cfg, seed=cfg.seed + k) for k in range(seeds)])

    def table(loop: BatchLoop) -> pd.DataFrame:
        parts = [h.assign(seed=cfg.seed + k) for k, h in enumerate(loop.histories())]
        return pd.concat(parts, ignore_index=True)

    train(loop, cfg.epochs, on_epoch=None if on_epoch is None else lambda lp: on_epoch(table(lp)))
    return table(loop)


def _nearest_cell(experiment: str, cell: tuple[float, float]) -> tuple[float, float]:
    """The grid cell nearest to ``cell`` on a log scale (0 is its own point)."""

    def near(values: tuple[float, ...], v: float) -> float:
        key = [abs(np.log10(x + 1e-6) - np.log10(v + 1e-6)) for x in values]
        return values[int(np.argmin(key))]

    etas_t, etas_s = eta_grid_values(experiment)
    return near(etas_t, cell[0]), near(etas_s, cell[1])


def live_figure(history: pd.DataFrame, cfg: TeachingConfig, grid: pd.DataFrame) -> plt.Figure:
    """A live run's curves (solid: the mean over its seeds, with their range
    shaded when there are several), with the grid's nearest cell (dashed, mean
    over its seeds, hatched: its 95 % interval) when ``grid`` holds runs of
    the same experiment."""
    fig, ax = plt.subplots(figsize=(8, 4.2), layout="constrained")
    agents = (
        ("teacher_return", plots.TEACHER, "Teacher"),
        ("student_return", plots.STUDENT, "Student"),
    )
    seeds = history.seed.nunique() if "seed" in history else 1
    for column, colour, who in agents:
        by_epoch = history.groupby("epoch")[column]
        mean = by_epoch.mean()
        label = (
            f"{who} (this run)" if seeds == 1 else f"{who} (mean of {seeds} seeds, range shaded)"
        )
        ax.plot(mean.index, mean.values, color=colour, lw=2, label=label)
        if seeds > 1:
            ax.fill_between(mean.index, by_epoch.min(), by_epoch.max(), color=colour, alpha=0.15)
    if not grid.empty:
        cell = _nearest_cell(cfg.experiment, (cfg.eta0_teacher, cfg.eta0_student))
        rows = grid[(grid.eta0_teacher == cell[0]) & (grid.eta0_student == cell[1])]
        rows = rows[rows.epoch <= max(cfg.epochs, 1)]
        n = rows.seed.nunique() if "seed" in rows else 0
        top = best_return(cfg.experiment)
        for column, colour, who in agents:
            by_epoch = rows.groupby("epoch")[column]
            mean = by_epoch.mean()
            label = f"{who}, grid η0_T = {cell[0]:g}, η0_S = {cell[1]:g} ({n} seeds)"
            ax.plot(mean.index, mean.values, color=colour, ls="--", lw=1.2, label=label)
            if n > 1:  # the grid cell's t 95 % interval of the mean, epoch by epoch,
                half = mean_half_width(by_epoch.std(), n)  # within the returns' range
                low, high = (mean - half).clip(lower=0.0), (mean + half).clip(upper=top)
                ax.fill_between(mean.index, low, high, color=colour, alpha=0.08, hatch="//",
                                lw=0)  # fmt: skip
    title = f"{cfg.experiment}, η0_T = {cfg.eta0_teacher:g}, η0_S = {cfg.eta0_student:g}"
    ax.set(xlim=(0, cfg.epochs), xlabel="epoch", ylabel="mean episode return", title=title)
    # Below the axes at the text's size: scaled to the page, it stays legible.
    fig.legend(loc="outside lower center", ncols=2)
    return fig


def _student_kwargs(text: str) -> dict[str, Any] | None:
    text = text.strip()
    if not text:
        return None
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        message = f"Student keyword arguments must be a JSON object, got {text!r}: {err}"
        raise ValueError(message) from None
    if not isinstance(value, dict):
        raise ValueError(f"Student keyword arguments must be a JSON object, got {text!r}")
    return value


def live_control(
    root: str | os.PathLike, experiment: str = "mountaincar-power", grid: str | None = None
) -> w.VBox:
    """Run ``ours`` with any weights and Student, live in a kernel, beside the
    nearest cell of an eta grid (:data:`~surprise_lib.chapters.eta_grid.GRIDS`;
    ``None``: the one chapter 11 reads, :func:`~surprise_lib.chapters.eta_grid.book_grid`)."""
    checks.one_of("experiment", experiment, EXPERIMENTS)
    grid = book_grid(root) if grid is None else checks.one_of("grid", grid, GRIDS)
    cfg0 = TeachingConfig(experiment=experiment, method="ours")
    chooser = w.Dropdown(options=list(EXPERIMENTS), value=experiment, description="experiment")
    eta_t = w.FloatText(cfg0.eta0_teacher, description="η0_T", step=0.001)
    eta_s = w.FloatText(cfg0.eta0_student, description="η0_S", step=0.001)
    kwargs = w.Text("", description="Student", placeholder='e.g. {"x_limit": 1.8}; blank: the pair')
    epochs = w.BoundedIntText(30, min=1, max=1000, description="epochs")
    seeds = w.BoundedIntText(4, min=1, max=8, description="seeds")
    button = w.Button(description="run", button_style="primary", icon="play")
    bar = w.IntProgress(0, min=0, max=1, description="epoch 0")
    message = w.HTML()
    image = w.Image(format="png")

    def start(_=None) -> None:
        message.value = ""
        try:
            cfg = live_config(chooser.value, eta_t.value, eta_s.value, epochs.value,
                              _student_kwargs(kwargs.value), seeds=seeds.value)  # fmt: skip
        except ValueError as err:
            message.value = f"<span style='color:#b00'>{_escape(err)}</span>"
            return
        on_grid = cfg.experiment in ETA_GRID_EXPERIMENTS
        cell_runs = grid_runs(root, cfg.experiment, grid) if on_grid else pd.DataFrame()
        bar.max, bar.value, button.disabled = cfg.epochs, 0, True

        def show(history: pd.DataFrame) -> None:
            bar.value = int(history.epoch.max()) + 1
            bar.description = f"epoch {bar.value}"
            image.value = png(live_figure(history, cfg, cell_runs), colors=None)  # each epoch

        try:
            history = live_run(cfg, show, seeds=seeds.value)
            last = history[history.epoch >= history.epoch.max() + 1 - LAST]
            message.value = (
                f"done: Student {last.student_return.mean():.1f}, Teacher "
                f"{last.teacher_return.mean():.1f} (mean of the last {last.epoch.nunique()} "
                f"epochs of {seeds.value} seed{'s' * (seeds.value > 1)})"
            )
        finally:
            button.disabled = False

    def paper_weights(change: dict[str, Any]) -> None:
        paper = TeachingConfig(experiment=change["new"], method="ours")
        eta_t.value, eta_s.value = paper.eta0_teacher, paper.eta0_student

    chooser.observe(paper_weights, names="value")
    button.on_click(start)
    row1 = w.HBox([chooser, eta_t, eta_s])
    row2 = w.HBox([kwargs, epochs, seeds, button, bar])
    return w.VBox([row1, row2, message, image])


def _escape(err: Exception) -> str:
    return str(err).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
