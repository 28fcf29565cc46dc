"""The claims read again other ways: other tails, medians, rank tests, deletions."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sp

from surprise_lib.analysis import sensitivity
from surprise_lib.analysis import verdicts as analysis

EPOCHS = 30
OFFSETS = np.array([-6.0, -3.0, -1.0, 1.0, 3.0, 6.0])  # one per seed, constant over epochs


def _runs(task: str, method: str, column: str, curves, **other) -> pd.DataFrame:
    """A long table of one arm: seed i follows ``curves[i]`` (one value per epoch)
    in ``column``; ``other`` gives further columns a value per epoch, the same
    for every seed, or per seed (a list of arrays)."""
    rows = []
    for seed, curve in enumerate(curves):
        for epoch in range(EPOCHS):
            extra = {k: (v[seed] if isinstance(v, list) else v)[epoch] for k, v in other.items()}
            rows.append({"experiment": task, "method": method, "variant": "default",
                         "seed": seed, "run": f"{task}/{method}/default/seed{seed}",
                         "epoch": epoch, column: float(curve[epoch]), **extra})  # fmt: skip
    return pd.DataFrame(rows)


def _curve(early: float, late: float) -> np.ndarray:
    """``early`` for epochs 0-19, ``late`` for the last ten."""
    return np.where(np.arange(EPOCHS) < 20, early, late)


def _student_gains(ours, surprise) -> tuple[pd.DataFrame, pd.Series]:
    """C2 Student gains on the short track (a > b claimed, margin 50): the
    table of the two arms and the row analysis.claims judges over it."""
    table = pd.concat([
        _runs("cartpole-xlimit", "ours", "student_return", ours),
        _runs("cartpole-xlimit", "surprise", "student_return", surprise),
    ], ignore_index=True)  # fmt: skip
    rows = analysis.claims("unused", claim="C2 Student gains", table=table)
    return table, rows[rows.task == "cartpole-xlimit"].iloc[0]


def test_a_late_rise_is_seen_by_the_last_ten_epochs_only():
    # Ours: 100 + o for epochs 10-19 and 300 + o for the last ten, so the mean
    # and the median of the last 20 are 200 + o; the rival stays at 200 + o.
    ours = [np.where(np.arange(EPOCHS) < 20, 100 + o, 300 + o) for o in OFFSETS]
    table, row = _student_gains(ours, [np.full(EPOCHS, 200 + o) for o in OFFSETS])
    assert row.verdict == "equivalent"  # identical arms, well inside ±50
    a, b = sensitivity.seed_values(table, row)
    np.testing.assert_allclose(a.to_numpy(), 200 + OFFSETS)
    np.testing.assert_allclose(sensitivity.seed_values(table, row, last=10)[0], 300 + OFFSETS)
    np.testing.assert_allclose(sensitivity.seed_values(table, row, how="median")[0], a)
    out = sensitivity.sensitivity(row.to_frame().T, table).iloc[0]
    assert (out.verdict, out.last10, out["median"]) == ("equivalent", "reproduced", "equivalent")
    # Identical samples: U at its mean (p = 1); every x + 50 above every y and
    # every x - 50 below: rank TOST p = 1 / C(12, 6), so alike.
    assert out.mann_whitney == "equivalent"
    assert (out.deletions, out.flips) == ("0 of 12", 0)


def test_one_wild_epoch_moves_the_mean_but_not_the_median():
    # Ours at 200 + o but for 2200 + o at epoch 12: the mean of the last 20 is
    # 300 + o, their median 200 + o, and the last ten never see the spike.
    ours = [np.where(np.arange(EPOCHS) == 12, 2200 + o, 200 + o) for o in OFFSETS]
    table, row = _student_gains(ours, [np.full(EPOCHS, 200 + o) for o in OFFSETS])
    assert row.verdict == "reproduced" and row.difference == pytest.approx(100)
    out = sensitivity.sensitivity(row.to_frame().T, table).iloc[0]
    assert (out.last10, out["median"]) == ("equivalent", "equivalent")
    assert out.mann_whitney == "reproduced"  # complete separation: exact p = 2 / 924
    assert out.flips == 0


def test_rank_tests_have_their_exact_small_sample_values():
    x, y = np.array([10.0, 11.0, 12.0]), np.array([0.0, 1.0, 2.0])
    p, p_tost, shift = sensitivity._rank_tests(x, y, margin=100.0)
    assert p == pytest.approx(2 / 20)  # the most extreme of C(6, 3) = 20 orderings, twice
    assert p_tost == pytest.approx(1 / 20)  # each one-sided test at its most extreme
    assert shift == 4.5  # U = 9 of 9 pairs, against 4.5 under no difference
    _, p_tost, shift = sensitivity._rank_tests(x, y, margin=5.0)
    assert p_tost == pytest.approx(1.0) and shift > 0  # x - 5 is still above every y


def _scipy_verdict(x: np.ndarray, y: np.ndarray, margin: float, level: float) -> str:
    """A claimed a > b judged with scipy's Welch tests (an implementation
    independent of the statsmodels one the library uses)."""
    if len(x) < 2 or len(y) < 2:
        return "inconclusive"
    p = sp.ttest_ind(x, y, equal_var=False).pvalue
    if p < level:
        return "reproduced" if x.mean() > y.mean() else "contradicted"
    low = sp.ttest_ind(x + margin, y, equal_var=False, alternative="greater").pvalue
    high = sp.ttest_ind(x - margin, y, equal_var=False, alternative="less").pvalue
    return "equivalent" if max(low, high) < level else "inconclusive"


def test_deletions_count_the_single_seeds_that_carry_the_verdict():
    rng = np.random.default_rng(4)
    a, b = 215 + rng.normal(0, 12, 8), 200 + rng.normal(0, 12, 8)
    ours = [np.full(EPOCHS, v) for v in a]
    table, row = _student_gains(ours, [np.full(EPOCHS, v) for v in b])
    expected = sum(
        _scipy_verdict(np.delete(a, i), b, 50, 0.05) != row.verdict for i in range(8)
    ) + sum(_scipy_verdict(a, np.delete(b, j), 50, 0.05) != row.verdict for j in range(8))
    assert _scipy_verdict(a, b, 50, 0.05) == row.verdict
    assert 0 < expected < 16  # the data were chosen so that some deletions flip it
    out = sensitivity.sensitivity(row.to_frame().T, table).iloc[0]
    assert (out.deletions, out.flips) == (f"{expected} of 16", expected)
    skipped = sensitivity.sensitivity(row.to_frame().T, table, deletions=False).iloc[0]
    assert skipped.deletions == "n/a" and skipped.flips is pd.NA


def test_two_seeds_an_arm_lose_the_verdict_with_any_one():
    table, row = _student_gains([np.full(EPOCHS, 300.0), np.full(EPOCHS, 302.0)],
                                [np.full(EPOCHS, 200.0), np.full(EPOCHS, 201.0)])  # fmt: skip
    assert row.verdict == "reproduced"
    assert sensitivity.sensitivity(row.to_frame().T, table).iloc[0].deletions == "4 of 4"


def test_a_plan_row_keeps_its_seeds_and_reads_an_open_look_as_continue():
    # Seeds 0-5 as in the late-rise case; seeds 6-9, past the row's stage,
    # would make every reading a clear gain if they were read.
    ours = [np.where(np.arange(EPOCHS) < 20, 100 + o, 300 + o) for o in OFFSETS]
    ours += [np.full(EPOCHS, 5000.0 + s) for s in range(4)]
    table, row = _student_gains(ours, [np.full(EPOCHS, 200 + o) for o in OFFSETS])
    row = row.copy()
    row["n_a"], row["n_b"], row["verdict"] = 6, 6, "equivalent"
    row["stage"], row["level"] = "2 of 5", 0.01
    a, _ = sensitivity.seed_values(table, row)
    assert list(a.index) == list(range(6))
    out = sensitivity.sensitivity(row.to_frame().T, table).iloc[0]
    # At the level 0.01 the exact rank TOST (p = 1 / 924) still passes.
    assert (out.verdict, out["median"], out.mann_whitney) == ("equivalent",) * 3
    assert out.last10 == "reproduced" and out.flips == 0
    # At 0.0005 the rank TOST cannot pass with six seeds a side (its least p is
    # 1 / 924): undecided before the last look, so the plan would go on.
    row["level"] = 0.0005
    out = sensitivity.sensitivity(row.to_frame().T, table).iloc[0]
    assert (out.verdict, out.mann_whitney) == ("equivalent", "continue")
    row["stage"] = "5 of 5"  # at the last look it is inconclusive
    assert sensitivity.sensitivity(row.to_frame().T, table).iloc[0].mann_whitney == "inconclusive"


def test_an_undecided_interim_look_is_continue_in_every_reading():
    # Two wide arms, mean 200 each: neither a difference nor sameness within ±50.
    table, row = _student_gains([np.full(EPOCHS, 200 + 20 * o) for o in OFFSETS],
                                [np.full(EPOCHS, 200 - 20 * o) for o in OFFSETS])  # fmt: skip
    assert row.verdict == "inconclusive"
    row = row.copy()
    row["stage"], row["level"] = "2 of 5", 0.01
    out = sensitivity.sensitivity(row.to_frame().T, table).iloc[0]
    assert (out.verdict, out.last10, out["median"], out.mann_whitney) == ("continue",) * 4
    assert (out.deletions, out.flips) == ("0 of 12", 0)  # "inconclusive" is no change


def test_rows_without_a_reading_say_so_and_a_wrong_table_is_refused():
    ours = [np.where(np.arange(EPOCHS) < 20, 100 + o, 300 + o) for o in OFFSETS]
    table, row = _student_gains(ours, [np.full(EPOCHS, 200 + o) for o in OFFSETS])
    early = row.copy()
    early["stage"], early["verdict"] = "0 of 4", "inconclusive"  # before the first look
    fisher = row.copy()
    fisher["statistic"] = analysis.FOUND_REWARD
    rows = pd.DataFrame([early, fisher])
    out = sensitivity.sensitivity(rows, table)
    assert (out[["last10", "median", "mann_whitney", "deletions"]] == "n/a").all().all()
    assert out.flips.isna().all() and out.flips.dtype == "Int64"
    assert list(out.verdict) == ["continue", "equivalent"]
    wrong = row.copy()
    wrong["verdict"] = "reproduced"
    with pytest.raises(ValueError, match="the table gives 'equivalent'"):
        sensitivity.sensitivity(wrong.to_frame().T, table)
    with pytest.raises(ValueError, match="lack the column"):
        sensitivity.sensitivity(rows.drop(columns="level"), table)
    with pytest.raises(ValueError, match="how must be one of"):
        sensitivity.seed_values(table, row, how="mode")
    short = row.copy()
    short["n_a"] = 7
    with pytest.raises(ValueError, match="judged on 7 seeds but the table holds 6"):
        sensitivity.seed_values(table, short)
    unknown = row.copy()
    unknown["task"] = "cartpole"
    with pytest.raises(ValueError, match="no claim"):
        sensitivity.claim_of(unknown)


def test_among_found_counts_teachers_without_reward_and_compares_the_rest():
    epoch = np.arange(EPOCHS)
    never, early, late = np.zeros(EPOCHS), (epoch == 3) * 0.5, (epoch == 25) * 0.5
    # Ours: seeds 0, 1 never earn and push gently; seed 2 earns late, 3-5 only
    # at epoch 3. The rival's seeds all earn late.
    force_ours = [0.2, 0.3, 0.8, 0.85, 0.9, 0.95]
    force_rival = [0.7, 0.75, 0.8, 0.85, 0.9, 0.95]
    success = [never, never, late, early, early, early]
    table = pd.concat([
        _runs("mountaincar-power", "ours", "teacher_mean_abs_action",
              [np.full(EPOCHS, f) for f in force_ours], teacher_success_rate=success),
        _runs("mountaincar-power", "surprise", "teacher_mean_abs_action",
              [np.full(EPOCHS, f) for f in force_rival], teacher_success_rate=[late] * 6),
    ], ignore_index=True)  # fmt: skip
    rows = analysis.claims("unused", claim="C3", table=table)
    found = sensitivity.among_found(table, rows)
    assert (found.n_a, found.n_b, found.never_a, found.never_b) == (6, 6, 2, 0)
    assert found.mean_a == pytest.approx(np.mean(force_ours[2:]))
    assert found.difference == pytest.approx(np.mean(force_ours[2:]) - np.mean(force_rival))
    p = sp.ttest_ind(force_ours[2:], force_rival, equal_var=False).pvalue
    assert found.p_welch == pytest.approx(p, rel=1e-9)
    p_all = sp.mannwhitneyu(force_ours, force_rival, alternative="two-sided").pvalue
    assert found.p_mann_whitney == pytest.approx(p_all)
    # Within the last 20 epochs only seed 2 of ours earned: one seed, no Welch test.
    recent = sensitivity.among_found(table, rows.iloc[0], earned_within=20)
    assert (recent.never_a, recent.never_b, recent.earned_within) == (5, 0, 20)
    assert recent.mean_a == pytest.approx(0.8) and math.isnan(recent.p_welch)
    with pytest.raises(ValueError, match="exactly one row of claim 'C9'"):
        sensitivity.among_found(table, rows, claim="C9")
    with pytest.raises(ValueError, match="earned_within must be"):
        sensitivity.among_found(table, rows, earned_within=0)
