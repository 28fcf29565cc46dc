"""The Fidelity notes' study tables, on runs whose answers are known."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from surprise_lib import studies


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
    first = studies.first_rewarded_epoch(runs)
    assert np.isnan(first[("cartpole", "ours", "raw", 0)])
    assert first[("cartpole", "ours", "raw", 1)] == 5
    assert first[("cartpole", "ours", "default", 1)] == 0
    table = studies.variant_table(runs, ["ours", "trpo"], ("raw", "default"))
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
    table = studies.model_table(runs, {"default": "authors'"})
    row = table.loc[("authors'", "ours")]
    assert row["Teacher at the goal"].startswith("1/2 [")
    assert row["Student at the goal"].startswith("2/2 [")
    assert row["median Student surprise (nats)"] == pytest.approx(0.5)
    assert row["median penalty η_S·KL"] == pytest.approx(0.25)


def test_read_sb3_reads_the_study_and_names_a_bad_folder(tmp_path) -> None:
    (tmp_path / "about.json").write_text(json.dumps({"experiment": "cartpole"}))
    with pytest.raises(ValueError, match="no seed"):
        studies.read_sb3(tmp_path)
    for seed in (0, 1, 10):
        pd.DataFrame({"epoch": [0, 1], "teacher_return": [0.0, 3.0], "episodes": [2, 2]}).to_csv(
            tmp_path / f"seed{seed}.csv", index=False
        )
    table = studies.read_sb3(tmp_path)
    assert sorted(table.seed.unique()) == [0, 1, 10] and set(table.method) == {"sb3-ppo"}
    rows = studies.learner_rows(table, {"sb3-ppo": "trusted"})
    assert rows.loc["trusted", "Teachers earning reward"] == "3 / 3"
    pd.DataFrame({"epoch": [0]}).to_csv(tmp_path / "seed2.csv", index=False)
    with pytest.raises(ValueError, match="seed2.csv: no column teacher_return"):
        studies.read_sb3(tmp_path)
