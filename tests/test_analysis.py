"""Per-seed statistics, Wilson intervals, Welch comparisons and snapshot replays."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd
import pytest

from surprise_lib import analysis
from surprise_lib.runner import execute
from surprise_lib.sweeps import RunSpec
from surprise_lib.teaching import TeachingConfig


def test_wilson_interval_known_values():
    # 4 of 10: the textbook Wilson 95 % interval (0.168, 0.687).
    low, high = analysis.wilson_interval(4, 10)
    assert (round(low, 3), round(high, 3)) == (0.168, 0.687)
    assert analysis.wilson_interval(0, 10)[0] == pytest.approx(0.0, abs=1e-12)
    assert analysis.wilson_interval(10, 10)[1] == pytest.approx(1.0)


def test_per_seed_means_the_last_epochs_of_each_run():
    table = pd.DataFrame(
        {
            "experiment": "e", "method": ["m"] * 6 + ["n"] * 6, "variant": "v", "seed": 0,
            "epoch": list(range(6)) * 2, "teacher_return": [0, 0, 0, 10, 20, np.nan] + [1] * 6,
        }
    )  # fmt: skip
    stat = analysis.per_seed(table, "teacher_return", last=3)
    assert stat[("e", "m", "v", 0)] == 15.0  # epochs 3-5, the NaN skipped
    assert stat[("e", "n", "v", 0)] == 1.0
    with pytest.raises(ValueError, match="no column"):
        analysis.per_seed(table, "student_retrun")


def test_compare_is_welchs_test_with_a_bootstrap_interval():
    rng = np.random.default_rng(0)
    a, b = pd.Series(rng.normal(1.0, 1.0, 12)), pd.Series(rng.normal(0.0, 2.0, 9))
    result = analysis.compare(a, b)
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    t = (a.mean() - b.mean()) / math.sqrt(va + vb)
    dof = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))
    from scipy import stats

    assert result.p_value == pytest.approx(2 * stats.t.sf(abs(t), dof), rel=1e-9)
    assert result.low < result.difference < result.high
    assert result.difference == pytest.approx(a.mean() - b.mean())
    assert analysis.compare(a + 100, b).verdict(expect_positive=True) == "reproduced"
    assert analysis.compare(a + 100, b).verdict(expect_positive=False) == "contradicted"
    same = pd.Series([100.0, 100.0, 100.0])
    assert analysis.compare(same, same).verdict(True) == "inconclusive"
    with pytest.raises(ValueError, match="at least 2 seeds"):
        analysis.compare(a[:1], b)


def test_compare_takes_an_arm_without_spread_quietly():
    """Every seed at the goal is common; Welch's test then has the other arm's
    degrees of freedom, and no warning reaches the page."""
    from scipy import stats

    a, b = pd.Series([0.0, 100.0, 0.0, 100.0, 100.0]), pd.Series([100.0] * 5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = analysis.compare(a, b)
    t = (a.mean() - 100.0) / math.sqrt(a.var(ddof=1) / len(a))
    assert result.p_value == pytest.approx(2 * stats.t.sf(abs(t), len(a) - 1), rel=1e-9)
    assert result.std_b == 0.0


def test_replay_runs_a_saved_teacher_snapshot(tmp_path):
    cfg = TeachingConfig(experiment="mountaincar-power", epochs=2, batch_size=200)
    spec = RunSpec(cfg, "tiny", snapshots=(0, 2))
    assert execute(spec, tmp_path).status == "done"
    episodes = analysis.replay(tmp_path / spec.path, 2, episodes=2, student=True)
    assert len(episodes) == 2
    first = episodes[0]
    assert list(first.columns) == ["obs0", "obs1", "action", "reward"]
    assert first.action.abs().max() <= 1.0  # what the environment applied
    assert len(first) <= 500
    again = analysis.replay(tmp_path / spec.path, 2, episodes=2, student=True)
    pd.testing.assert_frame_equal(first, again[0])
    with pytest.raises(ValueError, match="saved snapshots"):
        analysis.replay(tmp_path / spec.path, 1)
