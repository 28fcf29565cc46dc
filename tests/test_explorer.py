"""The eta grid's tables and figures, the static sliders and the live control (chapter 11)."""

from __future__ import annotations

import gc
import io
import math
import warnings
from dataclasses import replace
from pathlib import Path

import ipywidgets as w
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
import torch
from ipywidgets.widgets.widget_link import Link
from PIL import Image

from surprise_lib.analysis.verdicts import per_seed
from surprise_lib.chapters import eta_grid, explorer
from surprise_lib.engine.teaching import TeachingConfig, run_batch
from surprise_lib.experiments.runner import execute
from surprise_lib.experiments.sweeps import Sweep, Variant, eta_grid_values

torch.set_num_threads(1)
EXPERIMENT = "mountaincar-power"
ETAS_T, ETAS_S = eta_grid_values(EXPERIMENT)
# The paper's cell, the surprise maximiser's beside it, and a corner.
CELLS = [(ETAS_T[2], ETAS_S[2]), (ETAS_T[2], 0.0), (ETAS_T[0], ETAS_S[4])]


@pytest.fixture(scope="module")
def grid_root(tmp_path_factory) -> Path:
    """Two tiny grid cells of two seeds each, written by the runner, plus a
    run of another variant that the grid must ignore."""
    root = tmp_path_factory.mktemp("results")
    variants = tuple(
        Variant(f"eta0_teacher={t:g},eta0_student={s:g}", {"eta0_teacher": t, "eta0_student": s})
        for t, s in CELLS
    ) + (Variant("other", {"eta0_student": 0.2}),)
    sweep = Sweep("tiny", (EXPERIMENT,), ("ours",), (0, 1), variants=variants,
                  base={"epochs": 3, "batch_size": 200})  # fmt: skip
    for spec in sweep.runs():
        assert execute(spec, root).status == "done"
    return root


def test_grid_runs_reads_only_grid_cells_and_their_weights(grid_root: Path) -> None:
    runs = eta_grid.grid_runs(grid_root, EXPERIMENT)
    assert set(zip(runs.eta0_teacher, runs.eta0_student, strict=True)) == set(CELLS)
    assert len(runs) == len(CELLS) * 2 * 3  # cells x seeds x epochs
    assert all((grid_root / r / "manifest.json").is_file() for r in runs.run.unique())
    assert eta_grid.grid_runs(grid_root, "cartpole-xlimit").empty  # nothing run yet


def test_grid_runs_of_a_task_with_only_other_runs_is_empty(tmp_path: Path) -> None:
    spec = Sweep("one", (EXPERIMENT,), ("ours",), (0,), base={"epochs": 1, "batch_size": 200})
    assert execute(spec.runs()[0], tmp_path).status == "done"
    assert eta_grid.grid_runs(tmp_path, EXPERIMENT).empty
    with pytest.raises(ValueError, match="experiment"):
        eta_grid.grid_runs(grid_root, "mountaincar-powr")


def test_final_returns_are_the_seed_mean_of_each_runs_last_epochs(grid_root: Path) -> None:
    runs = eta_grid.grid_runs(grid_root, EXPERIMENT)
    finals = eta_grid.final_returns(runs, "student_return")
    by_seed = per_seed(runs, "student_return", eta_grid.LAST)
    for t, s in CELLS:
        label = f"eta0_teacher={t:g},eta0_student={s:g}"
        values = by_seed.xs(label, level="variant")
        assert finals.loc[(t, s), "mean"] == pytest.approx(values.mean())
        assert finals.loc[(t, s), "std"] == pytest.approx(values.std(), nan_ok=True)
        assert finals.loc[(t, s), "seeds"] == 2
    assert eta_grid.final_returns(runs.iloc[:0], "student_return").empty


def test_a_cells_interval_is_the_t_interval_of_its_seeds_mean(grid_root: Path) -> None:
    from scipy import stats

    runs = eta_grid.grid_runs(grid_root, EXPERIMENT)
    finals = eta_grid.final_returns(runs, "teacher_return")
    by_seed = per_seed(runs, "teacher_return", eta_grid.LAST)
    for t, s in CELLS:
        values = by_seed.xs(f"eta0_teacher={t:g},eta0_student={s:g}", level="variant")
        if values.std() > 0:
            low, high = stats.t.interval(0.95, len(values) - 1, values.mean(), stats.sem(values))
            assert finals.loc[(t, s), ["low", "high"]].tolist() == pytest.approx([low, high])
        else:  # no spread: the interval is the mean itself
            assert finals.loc[(t, s), "low"] == pytest.approx(finals.loc[(t, s), "high"])
    one = eta_grid.final_returns(runs[runs.seed == 0], "teacher_return")
    assert one.low.isna().all() and one.high.isna().all()  # one seed: no interval


def test_goal_shares_count_seeds_at_the_goal_with_wilson_intervals() -> None:
    runs = pd.DataFrame({
        "experiment": EXPERIMENT, "method": "ours", "variant": "v", "seed": [0, 1, 2, 3],
        "epoch": 0, "teacher_return": [100.0, 0.0, 50.0, 0.0],
        "eta0_teacher": 0.01, "eta0_student": 0.05,
    })  # fmt: skip
    shares = eta_grid.goal_shares(runs)
    row = shares.loc[(0.01, 0.05)]
    assert (row.seeds, row.reached, row.share) == (4, 2, 0.5)
    # Wilson's 95 % interval of 2 of 4, by its closed form.
    z, n, p = 1.959964, 4, 0.5
    centre, half = (p + z**2 / (2 * n)), z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2))
    expected = [(centre - half) / (1 + z**2 / n), (centre + half) / (1 + z**2 / n)]
    assert [row.low, row.high] == pytest.approx(expected, abs=1e-5)
    assert eta_grid.goal_shares(runs.iloc[:0]).empty


def _finals(cells: dict) -> pd.DataFrame:
    index = pd.MultiIndex.from_tuples(list(cells), names=["eta0_teacher", "eta0_student"])
    return pd.DataFrame(list(cells.values()), index=index, columns=["mean", "std", "seeds"])


def test_cells_that_differ_from_the_papers_are_those_welch_sets_apart() -> None:
    from scipy import stats

    paper = (ETAS_T[2], ETAS_S[2])
    finals = _finals({
        paper: (50.0, 10.0, 10), (ETAS_T[0], ETAS_S[0]): (80.0, 10.0, 10),
        (ETAS_T[1], ETAS_S[1]): (55.0, 10.0, 10), (ETAS_T[3], ETAS_S[3]): (100.0, 0.0, 10),
        (ETAS_T[4], ETAS_S[4]): (95.0, 1.0, 1),
    })  # fmt: skip
    marked = eta_grid.differs_from_paper(finals, EXPERIMENT)
    assert marked.to_dict() == {
        paper: False, (ETAS_T[0], ETAS_S[0]): True, (ETAS_T[1], ETAS_S[1]): False,
        (ETAS_T[3], ETAS_S[3]): True, (ETAS_T[4], ETAS_S[4]): False,
    }  # fmt: skip
    # The same decision as scipy's Welch test at 5 % from the same moments.
    ref = finals.loc[paper]
    for cell, row in finals.drop(paper).iterrows():
        if row.seeds > 1:
            a, b = (row["mean"], row["std"], row.seeds), (ref["mean"], ref["std"], ref.seeds)
            p = stats.ttest_ind_from_stats(*a, *b, equal_var=False).pvalue
            assert marked[cell] == (p < 0.05), cell
    # Both without spread: nothing to test; no paper's cell: nothing marked.
    flat = _finals({paper: (100.0, 0.0, 3), (ETAS_T[0], ETAS_S[0]): (0.0, 0.0, 3)})
    assert not eta_grid.differs_from_paper(flat, EXPERIMENT).any()
    assert not eta_grid.differs_from_paper(finals.drop(paper), EXPERIMENT).any()


def test_the_engine_grid_keeps_folders_of_its_own(tmp_path: Path) -> None:
    from surprise_lib.experiments.sweeps import SWEEPS

    old, new = SWEEPS["eta-grid"], SWEEPS["eta-grid-engine"]
    assert not old.paths() & new.paths()
    assert new.seeds == tuple(range(10)) and len(new.runs()) == 500
    cell = (ETAS_T[2], ETAS_S[2])
    spec = next(r for r in new.runs() if r.config.experiment == EXPERIMENT and r.config.seed == 0
                and (r.config.eta0_teacher, r.config.eta0_student) == cell)  # fmt: skip
    tiny = replace(spec, config=replace(spec.config, epochs=1, batch_size=200))
    assert execute(tiny, tmp_path).status == "done"
    assert eta_grid.grid_runs(tmp_path, EXPERIMENT).empty  # not the 3-seed grid's
    engine = eta_grid.grid_runs(tmp_path, EXPERIMENT, grid="engine")
    assert set(zip(engine.eta0_teacher, engine.eta0_student, strict=True)) == {cell}
    with pytest.raises(ValueError, match="grid"):
        eta_grid.grid_runs(tmp_path, EXPERIMENT, grid="fast")


def _grid_table(experiment: str, seeds: int, short: tuple | None = None) -> pd.DataFrame:
    """A grid's long table with every cell at ``seeds`` seeds, one cell (``short``) one fewer."""
    etas_t, etas_s = eta_grid_values(experiment)
    rows = [
        {"variant": f"engine,eta0_teacher={t:g},eta0_student={s:g}", "seed": k, "epoch": 0,
         "eta0_teacher": t, "eta0_student": s}
        for t in etas_t for s in etas_s for k in range(seeds - ((t, s) == short))
    ]  # fmt: skip
    return pd.DataFrame(rows)


def test_the_chapter_reads_the_engine_grid_only_once_every_cell_is_complete(monkeypatch) -> None:
    from surprise_lib.experiments.sweeps import ETA_GRID_EXPERIMENTS

    tables = {e: _grid_table(e, eta_grid.GRID_SEEDS["engine"]) for e in ETA_GRID_EXPERIMENTS}
    asked = []

    def fake_runs(root, experiment, grid="3-seed"):
        asked.append(grid)
        return tables[experiment]

    monkeypatch.setattr(eta_grid, "grid_runs", fake_runs)
    assert eta_grid.complete("r", "engine") and eta_grid.book_grid("r") == "engine"
    assert set(asked) == {"engine"}
    last = ETA_GRID_EXPERIMENTS[-1]
    etas_t, etas_s = eta_grid_values(last)
    for short in ((etas_t[0], etas_s[0]), (etas_t[4], etas_s[2])):
        tables[last] = _grid_table(last, eta_grid.GRID_SEEDS["engine"], short)
        assert not eta_grid.complete("r", "engine") and eta_grid.book_grid("r") == "3-seed"
    tables[last] = tables[last][tables[last].eta0_student != etas_s[1]]  # a column not run
    assert eta_grid.book_grid("r") == "3-seed"


@pytest.mark.parametrize("seeds", [3, 10])
def test_the_detectable_difference_has_the_power_asked_for(seeds: int) -> None:
    from scipy import stats

    rng = np.random.default_rng(seeds)
    table = _grid_table(EXPERIMENT, seeds).assign(student_return=0.0, experiment=EXPERIMENT,
                                                   method="ours")  # fmt: skip
    table["student_return"] = rng.normal(50.0, 12.0, len(table))
    difference, spread = eta_grid.detectable_difference(table, "student_return")
    finals = eta_grid.final_returns(table, "student_return")
    assert spread == pytest.approx(math.sqrt((finals["std"] ** 2).mean()))
    # The power of the two-sided t test at that difference, from the noncentral t.
    df, shift = 2 * seeds - 2, difference / spread * math.sqrt(seeds / 2)
    crit = stats.t.ppf(0.975, df)
    power = stats.nct.sf(crit, df, shift) + stats.nct.cdf(-crit, df, shift)
    assert power == pytest.approx(0.8, abs=1e-4)
    assert math.isnan(eta_grid.detectable_difference(table[table.seed == 0], "student_return")[0])


def test_tables_of_the_grid(grid_root: Path) -> None:
    runs = eta_grid.grid_runs(grid_root, EXPERIMENT)
    finals = eta_grid.final_returns(runs, "teacher_return")
    table = eta_grid.final_table(runs, "teacher_return")
    assert table.loc[ETAS_T[2], ETAS_S[2]] == pytest.approx(finals.loc[CELLS[0], "mean"])
    assert math.isnan(table.loc[ETAS_T[0], ETAS_S[2]])  # a cell not run
    goals = eta_grid.goal_table(runs)
    by_seed = per_seed(runs, "teacher_return", eta_grid.LAST)
    label = f"eta0_teacher={ETAS_T[2]:g},eta0_student={ETAS_S[2]:g}"
    assert goals.loc[ETAS_T[2], ETAS_S[2]] == (by_seed.xs(label, level="variant") > 0).sum()
    row = eta_grid.along_student_weight(runs, EXPERIMENT)
    assert list(row.eta0_S) == [ETAS_S[2]]  # the only nonzero weight run at the paper's eta0_T
    zero = by_seed.xs(f"eta0_teacher={ETAS_T[2]:g},eta0_student=0", level="variant")
    expected = per_seed(runs, "student_return", eta_grid.LAST)
    diff = (
        expected.xs(label, level="variant").mean()
        - expected.xs(f"eta0_teacher={ETAS_T[2]:g},eta0_student=0", level="variant").mean()
    )
    assert row.difference.iloc[0] == pytest.approx(diff, abs=0.05) and len(zero) == 2
    assert eta_grid.along_student_weight(runs.iloc[:0], EXPERIMENT).empty
    by_weight = eta_grid.pooled(runs, "eta0_teacher")
    assert by_weight.loc[ETAS_T[2], "runs"] == 4  # two cells of two seeds at the paper's eta0_T
    at_paper = by_seed[by_seed.index.get_level_values("variant").str.startswith(
        f"eta0_teacher={ETAS_T[2]:g},")]  # fmt: skip
    assert by_weight.loc[ETAS_T[2], "Teachers at the goal"] == (at_paper > 0).sum()
    with pytest.raises(ValueError, match="by"):
        eta_grid.pooled(runs, "eta0")


def test_cell_figure_refuses_a_cell_off_the_grid(grid_root: Path) -> None:
    runs = eta_grid.grid_runs(grid_root, EXPERIMENT)
    with pytest.raises(ValueError, match="not on mountaincar-power's grid"):
        eta_grid.cell_figure(runs, EXPERIMENT, (0.02, 0.05))


def test_png_reduces_a_plot_to_a_palette_that_looks_the_same(grid_root: Path) -> None:
    runs = eta_grid.grid_runs(grid_root, EXPERIMENT)
    full = eta_grid.png(eta_grid.cell_figure(runs, EXPERIMENT, CELLS[0]), colors=None)
    small = eta_grid.png(eta_grid.cell_figure(runs, EXPERIMENT, CELLS[0]))
    assert full.startswith(b"\x89PNG") and small.startswith(b"\x89PNG")
    with Image.open(io.BytesIO(full)) as a, Image.open(io.BytesIO(small)) as b:
        assert b.mode == "P" and a.size == b.size
        assert len(b.getcolors(256)) <= 128
        pixels = [np.asarray(im.convert("RGB"), dtype=float) for im in (a, b)]
    error = np.abs(pixels[0] - pixels[1])
    assert error.mean() < 2.0 and np.quantile(error, 0.999) < 40  # of 255
    assert len(small) < 0.6 * len(full)
    for bad in (1, 257, 2.5, "many"):
        with pytest.raises(ValueError, match=f"colors must be .*; got {bad!r}"):
            eta_grid.png(plt.figure(), colors=bad)


def _links(widget: w.Widget) -> list[tuple[w.Widget, str, w.Widget, str]]:
    """Every jslink whose source or target is ``widget``."""
    with warnings.catch_warnings():  # isinstance wakes deprecated lazy modules
        warnings.simplefilter("ignore")
        links = [obj for obj in gc.get_objects() if isinstance(obj, Link)]
    return [(*k.source, *k.target) for k in links if widget in (k.source[0], k.target[0])]


def test_grid_explorer_links_sliders_to_every_cell_in_the_browser(grid_root: Path) -> None:
    box = explorer.grid_explorer(grid_root, (EXPERIMENT, "cartpole-xlimit"))
    chooser, experiments = box.children
    assert (chooser, "index", experiments, "selected_index") in _links(chooser)
    for panel, name in zip(experiments.children, (EXPERIMENT, "cartpole-xlimit"), strict=True):
        (slider_t, slider_s), column = panel.children[0].children, panel.children[1]
        etas_t, etas_s = eta_grid_values(name)
        assert [v for _, v in slider_t.options] == list(etas_t)
        assert [v for _, v in slider_s.options] == list(etas_s)
        assert (slider_t, "index", column, "selected_index") in _links(slider_t)
        assert len(column.children) == len(etas_t)
        for row in column.children:
            assert (slider_s, "index", row, "selected_index") in _links(row)
            assert len(row.children) == len(etas_s)
        # The starting cell is the paper's; its caption gives its numbers.
        start = column.children[column.selected_index].children[column.children[0].selected_index]
        caption, image = start.children
        assert bytes(image.value).startswith(b"\x89PNG")
        if name == EXPERIMENT:
            assert f"η0_T = {etas_t[2]:g}, η0_S = {etas_s[2]:g}, 2 seeds: final" in caption.value
            assert "Teachers at the flag" in caption.value and "Wilson 95 %" in caption.value
        else:
            assert caption.value.endswith("not run yet")


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"eta0_teacher": -0.1}, "eta0_teacher"),
        ({"eta0_student": math.nan}, "eta0_student"),
        ({"eta0_student": "a lot"}, "eta0_student"),
        ({"epochs": 0}, "epochs"),
    ],
)
def test_live_config_gives_the_librarys_errors(changes: dict, field: str) -> None:
    args = {"eta0_teacher": 0.01, "eta0_student": 0.05, "epochs": 5, **changes}
    with pytest.raises(ValueError) as live:
        explorer.live_config(EXPERIMENT, **args)
    with pytest.raises(ValueError) as library:
        TeachingConfig(experiment=EXPERIMENT, method="ours", **args)
    assert str(live.value) == str(library.value) and field in str(live.value)


def test_live_config_refuses_long_runs_and_bad_students() -> None:
    refusal = r"is 1,000,000 Teacher steps; .* at most 120,000 \(at most 24 epochs with 1 seed\)"
    with pytest.raises(ValueError, match=refusal):
        explorer.live_config("halfcheetah-headangle", 0.001, 0.001, 200)
    # The limit is a size: the chapter's request (40 epochs, 3 seeds) is allowed
    # on every machine, one epoch more is not.
    assert explorer.live_config(EXPERIMENT, 0.01, 0.5, 40, seeds=3).epochs == 40
    with pytest.raises(ValueError, match=r"at most 40 epochs with 3 seeds"):
        explorer.live_config(EXPERIMENT, 0.01, 0.5, 41, seeds=3)
    with pytest.raises(ValueError, match="seeds must be an integer >= 1, got 0"):
        explorer.live_config(EXPERIMENT, 0.01, 0.5, 5, seeds=0)
    with pytest.raises(ValueError, match="unknown keyword argument"):
        explorer.live_config(EXPERIMENT, 0.01, 0.05, 5, {"pwer": 0.5})
    cfg = explorer.live_config("cartpole", 0.005, 0.005, 5, {"x_limit": 1.8})
    assert cfg.student_env_kwargs["x_limit"] == 1.8 and cfg.method == "ours"


def test_the_live_figures_grid_interval_stays_within_the_returns_range() -> None:
    cfg = explorer.live_config(EXPERIMENT, ETAS_T[2], ETAS_S[2], epochs=3)
    history = pd.DataFrame({"epoch": [0, 1, 2], "seed": 0, "teacher_return": [0.0, 50.0, 100.0],
                            "student_return": [0.0, 0.0, 100.0]})  # fmt: skip
    # Three seeds of the grid cell, one at the flag and two not: a t interval far
    # wider than MountainCar's returns, 0 to 100.
    grid = pd.DataFrame([
        {"epoch": e, "seed": k, "eta0_teacher": ETAS_T[2], "eta0_student": ETAS_S[2],
         "teacher_return": 100.0 * (k == 0), "student_return": 100.0 * (k == 0)}
        for e in range(3) for k in range(3)
    ])  # fmt: skip
    fig = explorer.live_figure(history, cfg, grid)
    shaded = [c for c in fig.axes[0].collections if c.get_hatch() == "//"]
    assert len(shaded) == 2  # the Teacher's and the Student's
    for band in shaded:
        y = np.concatenate([path.vertices[:, 1] for path in band.get_paths()])
        assert y.min() == 0.0 and y.max() == eta_grid.best_return(EXPERIMENT) == 100.0
    assert len(fig.legends) == 1
    plt.close(fig)


def test_live_run_reports_every_epoch_and_equals_the_librarys_run() -> None:
    cfg = TeachingConfig(experiment=EXPERIMENT, method="ours", epochs=3, batch_size=200)
    seen: list[int] = []
    history = explorer.live_run(cfg, lambda h: seen.append(len(h)), seeds=2)
    assert seen == [2, 4, 6] and sorted(history.seed.unique()) == [0, 1]
    reference = run_batch([replace(cfg, seed=1)], progress=False)[0]
    columns = [c for c in reference.columns if c != "wall_time_s"]
    one = history[history.seed == 1].reset_index(drop=True)
    pd.testing.assert_frame_equal(one[columns], reference[columns])
    with pytest.raises(ValueError, match=r"for 3 seeds is 600,000 Teacher steps"):
        explorer.live_config("halfcheetah-headangle", 0.001, 0.001, 40, seeds=3)


def test_live_control_shows_errors_and_runs(grid_root: Path) -> None:
    box = explorer.live_control(grid_root, EXPERIMENT)
    (chooser, eta_t, eta_s), (kwargs, epochs, seeds, button, bar) = (
        box.children[0].children,
        box.children[1].children,
    )
    message, image = box.children[2], box.children[3]
    eta_s.value = -1.0
    button.click()
    assert "eta0_student must be a finite number &gt;= 0, got -1.0" in message.value
    kwargs.value = "{power: 1}"
    eta_s.value = 0.05
    button.click()
    assert "must be a JSON object" in message.value
    kwargs.value = ""
    epochs.value, seeds.value = 2, 3
    button.click()
    assert message.value.startswith("done:") and bar.value == bar.max == 2
    assert "of 3 seeds" in message.value
    assert bytes(image.value).startswith(b"\x89PNG") and not button.disabled
    chooser.value = "cartpole-xlimit"
    assert (eta_t.value, eta_s.value) == (0.005, 0.005)  # that task's paper weights


def test_goal_pairs_count_students_beside_their_own_teachers() -> None:
    # Four runs of one cell: both reach, only the Teacher, only the Student, neither;
    # then the same rows reversed: each Student is counted beside its own Teacher.
    runs = pd.DataFrame({
        "experiment": EXPERIMENT, "method": "ours", "variant": "v", "seed": [0, 1, 2, 3],
        "epoch": 0, "teacher_return": [100.0, 80.0, 0.0, 0.0],
        "student_return": [90.0, 0.0, 30.0, 0.0],
        "eta0_teacher": 0.01, "eta0_student": 0.05,
    })  # fmt: skip
    counts = {"runs": 4, "teachers": 2, "followed": 1, "alone": 1}
    assert eta_grid.goal_pairs(runs) == counts
    assert eta_grid.goal_pairs(runs.iloc[::-1]) == counts
