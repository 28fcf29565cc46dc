"""The Fidelity notes' study tables, on runs whose answers are known."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from surprise_lib.chapters import departures


def _run(method: str, variant: str, seed: int, returns: list[float], **extra) -> pd.DataFrame:
    return pd.DataFrame({
        "experiment": "cartpole", "method": method, "variant": variant, "seed": seed,
        "epoch": np.arange(len(returns)), "teacher_return": returns, **extra,
    })  # fmt: skip


def test_first_rewarded_epoch_and_the_variant_table() -> None:
    never = [0.0] * 30
    late = [0.0] * 5 + [10.0] * 25
    runs = pd.concat([
        _run("ours", "raw", 0, never), _run("ours", "raw", 1, late),
        _run("ours", "default", 0, late), _run("ours", "default", 1, [20.0] * 30),
        _run("trpo", "raw", 0, never),  # one seed only: no row
        _run("trpo", "default", 0, late), _run("trpo", "default", 1, late),
    ])  # fmt: skip
    first = departures.first_rewarded_epoch(runs)
    assert np.isnan(first[("cartpole", "ours", "raw", 0)])
    assert first[("cartpole", "ours", "raw", 1)] == 5
    assert first[("cartpole", "ours", "default", 1)] == 0
    table = departures.variant_table(runs, ["ours", "trpo"], ("raw", "default"))
    assert list(table.index) == ["ours"]
    row = table.loc["ours"]
    assert row["earning reward, raw"] == "1 of 2" and row["earning reward, default"] == "2 of 2"
    assert row["median first rewarded epoch, raw"] == "5"
    assert row["final return, raw"] == "5.0 ± 7.1"  # last 20 epochs: 0 and 10
    assert row["difference [95 % CI]"].startswith("-10.0 [")


def test_model_table_counts_goals_and_the_student_penalty() -> None:
    kl = np.linspace(0.0, 1.0, 30)
    runs = pd.concat([
        _run("ours", "default", s, [0.0] * 30 if s == 0 else [1.0] * 30,
             student_return=[1.0] * 30, student_surprise=kl, eta_student=[0.5] * 30)
        for s in range(2)
    ])  # fmt: skip
    table = departures.model_table(runs, {"default": "authors'"})
    row = table.loc[("authors'", "ours")]
    assert row["Teacher at the goal"].startswith("1/2 [")
    assert row["Student at the goal"].startswith("2/2 [")
    assert row["median Student surprise (nats)"] == pytest.approx(0.5)
    assert row["median penalty η_S·KL"] == pytest.approx(0.25)


def test_read_sb3_reads_the_study_and_names_a_bad_folder(tmp_path) -> None:
    (tmp_path / "about.json").write_text(json.dumps({"experiment": "cartpole"}))
    with pytest.raises(ValueError, match="no seed"):
        departures.read_sb3(tmp_path)
    for seed in (0, 1, 10):
        pd.DataFrame({"epoch": [0, 1], "teacher_return": [0.0, 3.0], "episodes": [2, 2]}).to_csv(
            tmp_path / f"seed{seed}.csv", index=False
        )
    table = departures.read_sb3(tmp_path)
    assert sorted(table.seed.unique()) == [0, 1, 10] and set(table.method) == {"sb3-ppo"}
    rows = departures.learner_rows(table, {"sb3-ppo": "trusted"})
    assert rows.loc["trusted", "Teachers earning reward"] == "3 / 3"
    pd.DataFrame({"epoch": [0]}).to_csv(tmp_path / "seed2.csv", index=False)
    with pytest.raises(ValueError, match="seed2.csv: no column teacher_return"):
        departures.read_sb3(tmp_path)


def test_model_study_reads_goals_gaps_and_the_fisher_test() -> None:
    runs = pd.concat([
        _run(m, v, s, [float(goal)] * 30, student_surprise=[kl] * 30, eta_student=[0.5] * 30)
        for m, v, kl, goals in [
            ("ours", "default", 0.1, [0, 0, 0, 1]), ("surprise", "default", 0.2, [1, 1, 1, 1]),
            ("ours", "fit", 0.4, [1, 1, 1, 1]), ("surprise", "fit", 0.2, [1, 1, 0, 1]),
        ]
        for s, goal in enumerate(goals)
    ])  # fmt: skip
    study = departures.ModelStudy.of(runs)
    assert study.held("ours", "default") == (1, 4)
    assert study.held_over("surprise", ["default", "fit"]) == (7, 8)
    assert study.median_kl("fit") == pytest.approx(0.4)
    assert study.median_penalty("fit") == pytest.approx(0.4 * 0.5)
    assert study.gap("default").difference == pytest.approx(-0.75)
    assert study.fisher("fit", "default") == pytest.approx(1 / 7)  # 4/4 against 1/4
    assert study.failed("ours", "default").isna().all()  # three seeds, never rewarded
    assert list(study.failed("surprise", "fit").index) == [2]


def test_model_study_names_when_a_lost_goal_was_found() -> None:
    found_then_lost = [0.0] * 5 + [1.0] * 5 + [0.0] * 20
    runs = pd.concat([
        _run("ours", "default", 0, found_then_lost, student_surprise=[0.1] * 30),
        _run("ours", "default", 1, [1.0] * 30, student_surprise=[0.1] * 30),
    ])  # fmt: skip
    failed = departures.ModelStudy.of(runs).failed("ours", "default")
    assert failed.to_dict() == {0: 5.0}


@pytest.mark.parametrize(
    ("x", "shown"),
    [
        (5.057e-5, r"$5 \times 10^{-5}$"),
        (9.7e-4, r"$1 \times 10^{-3}$"),
        (2.0, r"$2 \times 10^{0}$"),
    ],
)
def test_power_of_ten_rounds_the_mantissa(x: float, shown: str) -> None:
    assert departures.power_of_ten(x) == shown
