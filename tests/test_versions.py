"""The check that two code versions give indistinguishable results."""

from __future__ import annotations

import numpy as np
import pandas as pd

from surprise_lib.versions import (
    batching_check,
    cpu_check,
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


def test_version_table_shows_a_check_in_few_columns():
    shown = version_table(version_check(fake_runs(30.0), ("cartpole-xlimit",)))
    assert shown.index.names == ["experiment", "method", "who"]
    columns = ["seeds (a / b)", "a", "b", "p (Welch)", "p (KS)", "same"]
    assert list(shown.columns) == columns
    row = shown.loc[("cartpole-xlimit", "ours", "Teacher")]
    assert row["seeds (a / b)"] == "10\u00a0/\u00a010" and "\u00a0± " in row["a"]
    assert row["a"].startswith("100.4") and row["p (Welch)"] == "< 0.001" and not row["same"]
    assert version_table(version_check(fake_runs(0.0), ("mountaincar",))).empty


def test_the_figure_has_a_panel_per_agent():
    fig = version_figure(fake_runs(0.0), ("cartpole-xlimit",))
    assert len(fig.axes) == 2 and len(fig.axes[0].lines) == 2


def test_batching_check_splits_one_variant_by_the_manifests(tmp_path, monkeypatch):
    from surprise_lib import results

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
    from surprise_lib import results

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
