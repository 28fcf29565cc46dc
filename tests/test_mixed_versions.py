"""The check that two code versions give indistinguishable results."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from surprise_lib.chapters.mixed_versions import (
    batching_check,
    cpu_check,
    detectable,
    partings,
    version_check,
    version_figure,
    version_table,
)


def fake_runs(shift: float) -> pd.DataFrame:
    rng = np.random.default_rng(0)
    rows = []
    for variant, offset in (("default", 0.0), ("batched", shift)):
        for seed in range(10):
            level = rng.normal(100 + offset, 5)
            for epoch in range(30):
                rows.append({
                    "experiment": "cartpole-xlimit", "method": "ours", "variant": variant,
                    "seed": seed, "run": f"{variant}/{seed}", "epoch": epoch,
                    "teacher_return": level, "student_return": level / 2,
                })  # fmt: skip
    return pd.DataFrame(rows)


def test_same_distributions_are_indistinguishable_and_shifted_ones_are_not():
    same = version_check(fake_runs(0.0), ("cartpole-xlimit",))
    assert list(same.who) == ["Teacher", "Student"]
    assert same.same.all() and (same.n_a == 10).all() and (same.n_b == 10).all()
    shifted = version_check(fake_runs(30.0), ("cartpole-xlimit",))
    assert not shifted.same.any()
    assert shifted.difference.iloc[0] < -20
    assert version_check(fake_runs(0.0), ("mountaincar",)).empty


def _t_power(difference: float, sd: float, n_a: int, n_b: int, alpha: float = 0.05) -> float:
    """Power of the two-sided two-sample t-test from the noncentral t."""
    df = n_a + n_b - 2
    shift = difference / (sd * np.sqrt(1 / n_a + 1 / n_b))
    critical = stats.t.isf(alpha / 2, df)
    return stats.nct.sf(critical, df, shift) + stats.nct.cdf(-critical, df, shift)


def test_detectable_is_the_difference_found_four_times_in_five():
    # Ten seeds a side, sd 1: the textbook standardised effect 1.32.
    assert detectable(10, 10, 1.0, 1.0) == pytest.approx(1.325, abs=1e-3)
    assert _t_power(detectable(10, 10, 1.0, 1.0), 1.0, 10, 10) == pytest.approx(0.8, abs=1e-6)
    # Unequal arms: the pooled sd, sqrt((9 * 3^2 + 19 * 1^2) / 28), scales it.
    pooled = np.sqrt((9 * 9 + 19 * 1) / 28)
    d = detectable(10, 20, 3.0, 1.0)
    assert _t_power(d, pooled, 10, 20) == pytest.approx(0.8, abs=1e-6)
    assert detectable(10, 20, 3.0, 1.0, alpha=0.01) > d  # a stricter test needs more
    assert detectable(40, 40, 1.0, 1.0) < detectable(10, 10, 1.0, 1.0)
    assert detectable(5, 5, 0.0, 0.0) == 0.0
    with pytest.raises(ValueError, match="at least 2 seeds, got 1 and 5"):
        detectable(1, 5, 1.0, 1.0)


def test_every_check_row_says_what_it_could_detect():
    same = version_check(fake_runs(0.0), ("cartpole-xlimit",))
    for r in same.itertuples():
        assert r.detectable == pytest.approx(detectable(r.n_a, r.n_b, r.sd_a, r.sd_b))
    teacher, student = same.detectable
    assert teacher == pytest.approx(2 * student)  # the Student's return is half the Teacher's
    assert 3 < teacher < 12  # about 1.3 sd of 5; a shift of 30 is far beyond it
    assert not version_check(fake_runs(30.0), ("cartpole-xlimit",)).same.any()


def test_version_table_shows_a_check_in_few_columns():
    check = version_check(fake_runs(30.0), ("cartpole-xlimit",))
    shown = version_table(check)
    assert shown.index.names == ["experiment", "method", "who"]
    columns = ["seeds (a / b)", "a", "b", "p (Welch / KS)", "detectable ±", "same"]
    assert list(shown.columns) == columns
    row = shown.loc[("cartpole-xlimit", "ours", "Teacher")]
    assert row["seeds (a / b)"] == "10\u00a0/\u00a010" and "\u00a0± " in row["a"]
    assert (
        row["a"].startswith("100.4")
        and row["p (Welch / KS)"].startswith("< 0.001")
        and not row["same"]
    )
    assert row["detectable ±"] == f"{check.detectable.iloc[0]:.1f}"
    assert version_table(version_check(fake_runs(0.0), ("mountaincar",))).empty


def test_the_figure_has_a_panel_per_agent():
    fig = version_figure(fake_runs(0.0), ("cartpole-xlimit",))
    assert len(fig.axes) == 2 and len(fig.axes[0].lines) == 2


def test_batching_check_splits_one_variant_by_the_manifests(tmp_path, monkeypatch):
    from surprise_lib.experiments import results

    runs = fake_runs(30.0).assign(variant="default")  # one variant: the manifests split it
    manifests = {
        run: {"status": "done", **({"batch": {"members": ["a", "b"]}} if b else {})}
        for run in runs.run.unique()
        for b in [run.startswith("batched")]
    }
    monkeypatch.setattr(
        results, "read_manifest", lambda d: manifests[d.relative_to(tmp_path).as_posix()]
    )
    check = batching_check(runs, tmp_path, ("cartpole-xlimit",))
    assert list(check.who) == ["Teacher", "Student"] and (check.n_a == 10).all()
    assert not check.same.any() and check.difference.iloc[0] < -20
    alone = runs[runs.run.str.startswith("default")]
    assert batching_check(alone, tmp_path, ("cartpole-xlimit",)).empty


def test_cpu_check_splits_one_variant_by_the_cpu_its_manifests_name(tmp_path, monkeypatch):
    from surprise_lib.experiments import results

    runs = fake_runs(30.0).assign(variant="default")
    cpu = {run: "AMD EPYC" if run.startswith("batched") else "Intel Xeon" for run in runs.run}
    monkeypatch.setattr(
        results, "read_manifest", lambda d: {"cpu": cpu[d.relative_to(tmp_path).as_posix()]}
    )
    check = cpu_check(runs, tmp_path)
    assert list(check.who) == ["Teacher", "Student"] and (check.n_a == 10).all()
    assert not check.same.any() and abs(check.difference.iloc[0]) > 20
    assert set(check.cpus) == {"AMD EPYC (a), Intel Xeon (b)"}  # a tie: by name
    assert cpu_check(runs, tmp_path, minimum=11).empty  # too few runs on each
    same = fake_runs(0.0).assign(variant="default")
    assert cpu_check(same, tmp_path).same.all()


def test_cpu_check_can_keep_only_the_runs_made_alone(tmp_path, monkeypatch):
    from surprise_lib.experiments import results

    runs = fake_runs(30.0).assign(variant="default")
    # Intel ran the "default" seeds, AMD the "batched" ones; seeds 0-3 of each
    # CPU trained in a batch.
    manifests = {
        run: {"cpu": "AMD EPYC" if run.startswith("batched") else "Intel Xeon",
              **({"batch": {"members": [run]}} if int(run.split("/")[1]) < 4 else {})}
        for run in runs.run.unique()
    }  # fmt: skip
    monkeypatch.setattr(
        results, "read_manifest", lambda d: manifests[d.relative_to(tmp_path).as_posix()]
    )
    every = cpu_check(runs, tmp_path)
    assert (every.n_a == 10).all() and (every.n_b == 10).all()
    alone = cpu_check(runs, tmp_path, alone_only=True)
    assert (alone.n_a == 6).all() and (alone.n_b == 6).all()
    assert alone.detectable.iloc[0] > 0 and not alone.same.any()
    assert cpu_check(runs, tmp_path, alone_only=True, minimum=7).empty


def test_partings_reads_a_parting_against_more_seeds():
    same, shifted = (version_check(fake_runs(d), ("cartpole-xlimit",)) for d in (0.0, 30.0))
    assert partings(same, same) == (
        "None of the 2 comparisons tells the versions apart at 5\u00a0%, "
        "on these seeds or over more."
    )
    assert partings(same, same.iloc[:0]).endswith("apart at 5\u00a0%.")
    # Parted on the few seeds; the wider check parts or does not.
    held = partings(shifted, shifted)
    assert held.startswith("2 of the 2 comparisons tell the versions apart at 5\u00a0%")
    assert held.count("and still parts over 10 and 10 seeds") == 2
    assert "cartpole-xlimit (ours, Teacher): 100." in held and "Welch / KS p < 0.001" in held
    faded = partings(shifted, same)
    assert "but not over 10 and 10 seeds" in faded and "still parts" not in faded
    assert "one or more part by chance alone at least 10\u00a0% of the time" in faded
    one = shifted.iloc[:1]
    assert partings(one, same.iloc[1:]).endswith(
        "with no wider comparison. With 1 comparison at 5\u00a0% each, one or more part "
        "by chance alone at least 5\u00a0% of the time when the versions are the same, if "
        "the comparisons are independent (a Student's return follows its Teacher's, so "
        "partings come in groups): a parting that does not hold over more seeds belongs "
        "to the draw of the fewer."
    )
    assert partings(same.iloc[:0], same) == ""
    # Parted over more seeds only: named, with its reading on the fewer.
    late = partings(same, shifted)
    assert late.startswith(
        "None of the 2 comparisons tells the versions apart at 5\u00a0% on these seeds. "
        "Over more seeds only, 2 part: cartpole-xlimit (ours, Teacher): 100."
    )
    assert late.count("over 10 and 10 seeds, Welch / KS p < 0.001") == 2
    assert late.count("on the fewer)") == 2 and "belongs to the draw" not in late
    assert late.endswith(
        "groups): a parting over more seeds only is either that chance or a difference "
        "of the versions too small for the fewer seeds to show."
    )
    mixed = partings(shifted.iloc[:1], shifted)
    assert mixed.startswith("1 of the 1 comparison tells")
    assert "Over more seeds only, 1 parts: " in mixed and "with no narrower comparison" in mixed
    assert "the fewer, and a parting over more seeds only" in mixed
