"""The book's recurring figures: titled, labelled, with legends, and the
mean ± std band of the learning curves equal to numbers computed by hand."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from matplotlib.colors import LogNorm, to_hex

from surprise_lib.chapters import bands, plots


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def tiny_runs() -> pd.DataFrame:
    """Two methods, two seeds, three epochs."""
    rows = []
    for method, offset in [("ours", 0.0), ("surprise", 10.0)]:
        for seed, teacher in [(0, [0.0, 50.0, 100.0]), (1, [0.0, 0.0, 50.0])]:
            for epoch, ret in enumerate(teacher):
                rows.append(
                    {"epoch": epoch, "seed": seed, "method": method,
                     "teacher_return": ret + offset, "student_return": ret / 2}
                )  # fmt: skip
    return pd.DataFrame(rows)


def assert_labelled(ax) -> None:
    assert ax.get_title()
    assert ax.get_xlabel() and ax.get_ylabel()
    legend = ax.get_legend()
    assert legend is not None and [t.get_text() for t in legend.get_texts()]


def test_colours_are_the_books():
    assert plots.TEACHER == "#1f77b4" and plots.STUDENT == "#d62728"
    assert not {plots.TEACHER, plots.STUDENT} & set(plots.METHOD_COLOURS.values())
    assert plots.TEACHER not in plots.OTHERS and plots.STUDENT not in plots.OTHERS


def test_style_sets_rcparams():
    plots.style()
    assert matplotlib.rcParams["axes.grid"] is True
    assert matplotlib.rcParams["figure.dpi"] == 90


def test_mean_std_by_hand():
    stats = plots.mean_std(tiny_runs().query("method == 'ours'"), "teacher_return")
    np.testing.assert_allclose(stats["mean"], [0.0, 25.0, 75.0])
    # sample standard deviation of two values a, b is |a - b| / sqrt(2)
    np.testing.assert_allclose(stats["std"], [0.0, 50 / np.sqrt(2), 50 / np.sqrt(2)])
    assert list(stats["n"]) == [2, 2, 2]


def test_mean_std_of_one_seed_has_no_spread():
    stats = plots.mean_std(tiny_runs().query("seed == 0 and method == 'ours'"), "teacher_return")
    assert (stats["std"] == 0).all()


def test_learning_curves_lines_and_bands():
    ax = plots.learning_curves(tiny_runs())
    assert_labelled(ax)
    assert len(ax.get_lines()) == 4  # 2 methods x Teacher and Student
    ours_teacher, ours_student, surprise_teacher, _ = ax.get_lines()
    np.testing.assert_allclose(ours_teacher.get_ydata(), [0.0, 25.0, 75.0])
    # One colour per method; the Teacher solid, the Student dashed.
    assert to_hex(ours_teacher.get_color()) == plots.METHOD_COLOURS["ours"].lower()
    assert to_hex(ours_student.get_color()) == plots.METHOD_COLOURS["ours"].lower()
    assert to_hex(surprise_teacher.get_color()) == plots.METHOD_COLOURS["surprise"].lower()
    assert ours_teacher.get_linestyle() == "-" and ours_student.get_linestyle() == "--"
    # The first band is mean -/+ standard error (std / sqrt(2) for two seeds).
    band = ax.collections[0].get_paths()[0].vertices
    sem = 50 / np.sqrt(2) / np.sqrt(2)
    for x, (mean, half) in enumerate([(0.0, 0.0), (25.0, sem), (75.0, sem)]):
        at_x = band[np.isclose(band[:, 0], x), 1]
        want = sorted({round(mean - half, 9), round(mean + half, 9)})
        np.testing.assert_allclose(sorted({*at_x.round(9)}), want, atol=1e-9)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels[:2] == [
        "balancing Teacher, Teacher's return",
        "balancing Teacher, Student's return",
    ]
    assert not any("_" in label for label in labels)  # words, never column names
    assert "standard error" in ax.get_title()


def test_bands_stay_inside_the_returns_range():
    """A 0/100 return: mean ± std would dip below 0; every band is clipped to [0, 100]."""
    runs = pd.DataFrame(
        {
            "epoch": [0, 0, 0, 1, 1, 1],
            "seed": [0, 1, 2] * 2,
            "teacher_return": [0.0, 0.0, 100.0, 100.0, 100.0, 0.0],
        }
    )
    std = bands.band(runs, "teacher_return", kind="std")
    assert std["low"].min() == 0.0 and std["high"].max() == 100.0
    raw = plots.mean_std(runs, "teacher_return")
    assert (raw["mean"] - raw["std"]).min() < 0  # what the clip prevents
    quantile = bands.band(runs, "teacher_return", kind="quantile")
    np.testing.assert_allclose(quantile["centre"], [0.0, 100.0])
    np.testing.assert_allclose(quantile["low"], [0.0, 50.0])
    with pytest.raises(ValueError, match="band must be one of"):
        bands.band(runs, "teacher_return", kind="minmax")


def test_wilson_band_counts_the_seeds_that_succeed():
    from surprise_lib.analysis.verdicts import wilson_interval

    runs = pd.DataFrame(
        {
            "epoch": [0, 0, 0, 0, 1, 1, 1, 1],
            "seed": [0, 1, 2, 3] * 2,
            "teacher_return": [0.0, 100.0, 100.0, 100.0, 0.0, 0.0, 0.0, 100.0],
        }
    )
    wilson = bands.band(runs, "teacher_return", kind="wilson")
    np.testing.assert_allclose(wilson["centre"], [0.75, 0.25])  # 3 of 4 seeds, then 1 of 4
    assert (wilson["low"].iloc[0], wilson["high"].iloc[0]) == pytest.approx(wilson_interval(3, 4))
    assert (wilson["low"] >= 0).all() and (wilson["high"] <= 1).all()


def test_one_name_and_one_distinct_colour_per_method():
    from surprise_lib.engine.config import METHODS

    assert set(plots.METHOD_NAMES) == set(plots.METHOD_COLOURS) == set(METHODS)
    assert len(set(plots.METHOD_COLOURS.values())) == len(METHODS)
    assert len(set(plots.METHOD_NAMES.values())) == len(METHODS)
    assert plots.method_name("ours") == "balancing Teacher"
    assert plots.column_name("student_return") == "Student's return"
    assert plots.column_name("value_loss") == "value loss"


def test_learning_curves_smooth_each_run_before_averaging():
    """smooth=2: each run's trailing 2-row mean, then mean over seeds, per method."""
    ax = plots.learning_curves(tiny_runs(), "teacher_return", smooth=2)
    # ours: seed 0 -> [0, 25, 75], seed 1 -> [0, 0, 25]; mean [0, 12.5, 50]
    np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), [0.0, 12.5, 50.0])
    np.testing.assert_allclose(ax.get_lines()[1].get_ydata(), [10.0, 22.5, 60.0])  # surprise
    shuffled = tiny_runs().sample(frac=1.0, random_state=0)
    again = plots.learning_curves(shuffled, "teacher_return", smooth=2)
    by_label = {line.get_label(): line for line in again.get_lines()}
    np.testing.assert_allclose(by_label["balancing Teacher"].get_ydata(), [0.0, 12.5, 50.0])
    with pytest.raises(ValueError, match="smooth"):
        plots.learning_curves(tiny_runs(), smooth=0)


def test_learning_curves_one_column_colours_groups():
    colours = {"ours": plots.TEACHER, "surprise": plots.OTHERS[0]}
    ax = plots.learning_curves(tiny_runs(), "teacher_return", colours=colours,
                               labels={"ours": "balancing"})  # fmt: skip
    assert_labelled(ax)
    assert [to_hex(line.get_color()) for line in ax.get_lines()] == list(colours.values())
    assert [t.get_text() for t in ax.get_legend().get_texts()] == [
        "balancing",
        "surprise maximisation",
    ]
    np.testing.assert_allclose(ax.get_lines()[1].get_ydata(), [10.0, 35.0, 85.0])


def test_phase_portrait_coloured_by_force():
    rng = np.random.default_rng(0)
    obs = np.c_[rng.uniform(-1.2, 0.6, 50), rng.uniform(-0.07, 0.07, 50)]
    force = rng.uniform(-2, 2, 50)
    ax = plots.phase_portrait(obs, force, legend="demonstrations")
    assert_labelled(ax)
    assert ax.get_xlim() == plots.POSITION and ax.get_ylim() == plots.VELOCITY
    points = ax.collections[0]
    norm = points.norm
    assert norm.vmin == -norm.vmax == -np.abs(force).max()
    assert len(ax.figure.axes) == 2  # the colour bar
    assert ax.figure.axes[1].get_ylabel() == "force"


def test_phase_portrait_plain_points():
    ax = plots.phase_portrait(np.zeros((3, 2)), legend="states", title="t", colorbar=False)
    assert_labelled(ax)
    assert len(ax.figure.axes) == 1


def test_grid_round_trip():
    X, V, grid = plots.mountaincar_grid(7)
    assert X.shape == V.shape == (7, 7) and grid.shape == (49, 2) and grid.dtype == np.float32
    np.testing.assert_array_equal(grid[:, 0].reshape(X.shape), X.astype(np.float32))
    assert grid[:, 0].min() == pytest.approx(-1.2) and grid[:, 1].max() == pytest.approx(0.07)


def test_surprise_map_log_scale_and_seen_states():
    X, V, grid = plots.mountaincar_grid(10)
    values = np.exp(grid[:, 0] * 3)
    values[0] = -1.0  # a negative estimate is drawn at the bottom of the scale
    ax = plots.surprise_map(X, V, values, seen=grid[:5])
    assert_labelled(ax)
    mesh = ax.collections[0]
    assert isinstance(mesh.norm, LogNorm)
    assert mesh.get_array().min() >= mesh.norm.vmin > 0
    assert ax.figure.axes[1].get_ylabel().startswith("surprise")


def test_state_map_into_given_axes():
    X, V, grid = plots.mountaincar_grid(5)
    fig, (a, b) = plt.subplots(1, 2)
    out = plots.state_map(X, V, grid[:, 1], ax=b, label="force", title="mean action")
    assert out is b and b.get_title() == "mean action" and a.get_title() == ""


def test_figures_carry_their_title_and_description() -> None:
    import io

    import matplotlib.pyplot as plt
    from PIL import Image

    from surprise_lib.chapters import figure_text

    fig, (left, right) = plt.subplots(1, 2)
    left.plot([0, 1], [0, 1], label="Teacher")
    left.legend()
    left.set(title="Returns", xlabel="epoch", ylabel=r"return at $\eta_{0,S}$")
    right.imshow([[0, 1], [1, 0]])
    fig.suptitle(r"The grid at $\eta_{0,T} = 0.01$")
    title, description = figure_text.describe(fig)
    assert title == r"The grid at $\eta_{0,T} = 0.01$"
    assert description.startswith("Chart: The grid at η_0,T = 0.01. Panel 1: Returns;")
    assert "vertical axis: return at η_0,S" in description and "legend: Teacher" in description
    assert "Panel 2:" in description and "heat map" in description
    text = Image.open(io.BytesIO(figure_text.png(fig))).text
    assert text["Title"] == title and text["Description"] == description
    assert text["Smallest text"] == f"10 pt at {fig.dpi:g} dpi"
    left.tick_params(labelsize=6.5)  # the smallest text drawn: the left tick labels
    text = Image.open(io.BytesIO(figure_text.png(fig))).text
    assert text["Smallest text"] == f"6.5 pt at {fig.dpi:g} dpi"
    assert figure_text.smallest_text(plt.figure()) is None
    plt.close("all")


def test_a_caption_says_what_to_see_and_is_not_drawn() -> None:
    import io

    from PIL import Image

    from surprise_lib.chapters import figure_text

    fig, (left, right) = plt.subplots(1, 2)
    left.plot([0, 1], [0, 1], label="Teacher")
    right.plot([0, 1], [1, 0], label="Student")
    left.set_title("Returns")
    fig.suptitle("The grid")
    fig.legend(*left.get_legend_handles_labels(), loc="outside lower center")
    drawn = {t.get_text() for t in fig.findobj(matplotlib.text.Text)}
    assert plots.caption is figure_text.caption
    assert plots.caption(fig, "  The Teacher rises\n while the Student falls. ") is fig
    assert {t.get_text() for t in fig.findobj(matplotlib.text.Text)} == drawn  # not drawn
    title, description = figure_text.describe(fig)
    assert title == "The Teacher rises while the Student falls."  # before the suptitle
    assert description.startswith("Chart: The Teacher rises while the Student falls. Panel 1")
    assert description.endswith("Legend of the figure: Teacher.")  # fig.legend, in words
    assert Image.open(io.BytesIO(figure_text.png(fig))).text["Title"] == title


def test_how_large_a_figures_smallest_text_appears() -> None:
    from surprise_lib.chapters import figure_text

    plots.style()  # figures at the book's 90 dpi

    assert figure_text.parse_smallest("7.5 pt at 90 dpi") == (7.5, 90.0)
    # 10 pt at 90 dpi is 12.5 pixels of the PNG; a 1180-pixel PNG in the 672 px
    # column shows them at 7.1 px, the size chapter 10's figures had.
    assert figure_text.shown_px("10 pt at 90 dpi", 1180, 672) == pytest.approx(12.5 * 672 / 1180)
    assert figure_text.shown_px("8 pt at 72 dpi", 662, 662) == pytest.approx(8.0)
    for bad in ("10pt", "10 px at 90 dpi", ""):
        with pytest.raises(ValueError, match="not a Smallest text field"):
            figure_text.parse_smallest(bad)
    with pytest.raises(ValueError, match="natural_width"):
        figure_text.shown_px("10 pt at 90 dpi", 0, 672)
    wide, narrow = plt.subplots(figsize=(13, 3))[0], plt.subplots(figsize=(6, 3))[0]
    for fig in (wide, narrow):
        fig.axes[0].plot([0, 1], [0, 1])  # its only text: the tick labels, not drawn yet
        fig.axes[0].tick_params(labelsize=10)
    wide_px = figure_text.png_px(figure_text.png(wide))
    assert wide_px < figure_text.LEGIBLE_PX < 10 * 90 / 72  # scaled down: too small
    assert figure_text.png_px(figure_text.png(wide), figure_text.FULL_WIDTH_PX) > wide_px
    assert figure_text.png_px(figure_text.png(narrow)) == pytest.approx(10 * 90 / 72)
    assert figure_text.png_px(_blank_png()) is None


def _blank_png() -> bytes:
    import io

    from PIL import Image

    out = io.BytesIO()
    Image.new("RGB", (10, 10)).save(out, format="png")
    return out.getvalue()


def test_the_eta_grids_figures_are_legible_in_the_sliders() -> None:
    """Chapter 11's sliders show each cell's PNG eta_grid.SHOWN_PX wide, its
    own width: its text, the heat maps' numbers and ticks included, is at
    least figure_text.LEGIBLE_PX there, and the PNG says so."""
    import io

    from PIL import Image

    from surprise_lib.chapters import eta_grid, figure_text
    from surprise_lib.experiments.sweeps import eta_grid_values

    experiment = "mountaincar-power"
    etas_t, etas_s = eta_grid_values(experiment)
    rows = [
        {"experiment": experiment, "method": "ours", "variant": f"t={t:g},s={s:g}",
         "seed": seed, "epoch": epoch, "eta0_teacher": t, "eta0_student": s,
         "teacher_return": 10.0 * epoch + seed, "student_return": 5.0 * epoch}
        for t in etas_t[:2] for s in etas_s for seed in (0, 1) for epoch in range(3)
    ]  # fmt: skip
    runs = pd.DataFrame(rows)
    data = eta_grid.png(eta_grid.cell_figure(runs, experiment, (etas_t[0], etas_s[2])))
    with Image.open(io.BytesIO(data)) as image:
        field, width = image.text["Smallest text"], image.width
    assert field.endswith("pt at 72 dpi")  # the widget's resolution, not the figure's
    assert width == eta_grid.SHOWN_PX  # shown at its own size, not resampled
    assert figure_text.shown_px(field, width, eta_grid.SHOWN_PX) >= figure_text.LEGIBLE_PX
    assert figure_text.png_px(eta_grid.png(plt.figure(), colors=None)) is None
