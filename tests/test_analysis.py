"""Per-seed statistics, Wilson intervals, Welch comparisons and snapshot replays."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from surprise_lib.analysis import verdicts as analysis
from surprise_lib.core import stats
from surprise_lib.engine.teaching import TeachingConfig
from surprise_lib.experiments.runner import execute
from surprise_lib.experiments.sweeps import RunSpec

REPO = Path(__file__).resolve().parents[1]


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


# --- The verdict table --------------------------------------------------------


def _welch_closed_form(x, y):
    from scipy import stats

    va, vb = x.var(ddof=1) / len(x), y.var(ddof=1) / len(y)
    se = math.sqrt(va + vb)
    dof = (va + vb) ** 2 / (va**2 / (len(x) - 1) + vb**2 / (len(y) - 1))
    return x.mean() - y.mean(), se, dof, stats.t


def test_welch_interval_and_tost_match_their_closed_forms():
    rng = np.random.default_rng(1)
    x, y = rng.normal(3.0, 1.0, 8), rng.normal(2.0, 3.0, 11)
    d, se, dof, t = _welch_closed_form(x, y)
    p, low, high = stats.welch(x, y)
    assert p == pytest.approx(2 * t.sf(abs(d) / se, dof), rel=1e-9)
    assert (low, high) == pytest.approx((d - t.ppf(0.975, dof) * se, d + t.ppf(0.975, dof) * se))
    for margin in (0.5, 2.0, 6.0):
        # TOST: the larger p of H0 d <= -margin and H0 d >= +margin.
        expected = max(t.sf((d + margin) / se, dof), t.sf((margin - d) / se, dof))
        assert stats.tost(x, y, margin) == pytest.approx(expected, rel=1e-9)


def test_power_and_seeds_match_the_noncentral_t():
    from scipy import stats

    n_a, n_b, effect = 10, 7, 0.9
    df, nc = n_a + n_b - 2, effect * math.sqrt(n_a * n_b / (n_a + n_b))
    crit = stats.t.ppf(0.975, df)
    expected = stats.nct.sf(crit, df, nc) + stats.nct.cdf(-crit, df, nc)
    assert analysis._power(effect * 2.0, 2.0, 1.0, n_a, n_b, 0.05, 1) == pytest.approx(expected)
    # The textbook figure: a standardised effect of 0.5 needs 64 per arm for 80 %.
    assert analysis._seeds_for(0.8, 0.5, 1.0, 1.0, 0.05, 1) == 64
    assert analysis._power(1.0, 1.0, 1.0, 2, 2, 0.05, 1) < 0.8  # and fewer fall short
    # Huge effects: statsmodels returns NaN for a power of 1; we return 1.
    assert analysis._power(50.0, 1.0, 1.0, 10, 10, 0.05, 1) == 1.0
    # TOST: a true difference at or beyond the margin is never shown equivalent.
    assert analysis._seeds_for(0.8, 1.0, 1.0, 1.0, 0.05, 0) == math.inf
    n = analysis._seeds_for(0.8, 0.0, 1.0, 1.0, 0.05, 0)
    assert analysis._power(0.0, 1.0, 1.0, n, n, 0.05, 0) >= 0.8
    assert analysis._power(0.0, 1.0, 1.0, n - 1, n - 1, 0.05, 0) < 0.8


def test_decide_covers_every_verdict():
    decide = analysis.decide
    assert decide(1, +3.0, 0.01, 0.9, 0.05) == "reproduced"
    assert decide(-1, -3.0, 0.01, 0.9, 0.05) == "reproduced"
    assert decide(1, -3.0, 0.01, 0.9, 0.05) == "contradicted"
    assert decide(1, 0.1, 0.6, 0.01, 0.05) == "equivalent"  # the claimed effect is ruled out
    assert decide(1, 0.1, 0.6, 0.3, 0.05) == "inconclusive"
    assert decide(0, 0.1, 0.6, 0.01, 0.05) == "equivalent"
    assert decide(0, 0.1, 0.01, 0.01, 0.05) == "equivalent"  # a difference inside the margin
    assert decide(0, 9.0, 0.01, 0.9, 0.05) == "contradicted"
    assert decide(0, 0.1, 0.6, 0.3, 0.05) == "inconclusive"
    # A stricter look of a sequential plan turns a 5 % result into no verdict.
    assert decide(1, 3.0, 0.01, 0.9, 0.001) == "inconclusive"
    assert set(analysis.VERDICTS) == {"reproduced", "contradicted", "equivalent", "inconclusive"}
    with pytest.raises(ValueError, match="direction"):
        decide(2, 1.0, 0.01, 0.9, 0.05)
    with pytest.raises(ValueError, match="alpha"):
        decide(1, 1.0, 0.01, 0.9, 1.5)


def _runs(task, method, values, column, variant="default"):
    return pd.DataFrame([
        {"experiment": task, "method": method, "variant": variant, "seed": seed,
         "epoch": epoch, column: value}
        for seed, value in enumerate(values) for epoch in range(3)
    ])  # fmt: skip


def test_claims_judges_synthetic_arms():
    rng = np.random.default_rng(2)
    noise = rng.normal(0, 1, 12)
    table = pd.concat([
        # C2 Teachers alike on MountainCar: two arms a point apart (margin 10).
        _runs("mountaincar-power", "ours", 50 + noise, "teacher_return"),
        _runs("mountaincar-power", "surprise", 51 + noise[::-1], "teacher_return"),
        # C3: the balancing Teacher's forces larger, as the paper says ...
        _runs("mountaincar-power", "ours", 0.9 + 0.01 * noise, "teacher_mean_abs_action"),
        _runs("mountaincar-power", "surprise", 0.5 + 0.01 * noise, "teacher_mean_abs_action"),
        # ... and C2's Students on the pole-mass pair, worse than the rival's.
        _runs("cartpole-polemass", "ours", 100 + noise, "student_return"),
        _runs("cartpole-polemass", "surprise", 300 + noise, "student_return"),
    ])  # fmt: skip
    verdicts = analysis.claims("unused", table=table).set_index(["claim", "task"]).verdict
    assert verdicts[("C2 Teachers alike", "mountaincar-power")] == "equivalent"
    assert verdicts[("C3 larger forces", "mountaincar-power")] == "reproduced"
    assert verdicts[("C2 Student gains", "cartpole-polemass")] == "contradicted"
    # An arm without runs is reported, with its count, and judged inconclusive.
    assert verdicts[("C4 heavier weight", "halfcheetah-headangle")] == "inconclusive"
    from surprise_lib.analysis import report

    empty = report.verdict_table(analysis.claims("unused", claim="C4", table=table))
    assert empty.iloc[0]["a"] == report.MISSING and "nan" not in empty.to_string()
    mountaincar = analysis.claims("unused", claim="C2 Teachers alike", table=table)
    row = mountaincar.set_index("task").loc["mountaincar-power"]
    assert (row.n_a, row.n_b, row.test) == (12, 12, "TOST ±10")
    assert row.difference == pytest.approx(-1.0)
    assert row.p_value == row.p_tost
    # An equivalent row shows the interval that goes with TOST: the 1 - 2 alpha
    # Welch interval, inside the margin, and narrower than the 1 - alpha one.
    assert -10 < row.tost_low < row.difference < row.tost_high < 10
    assert row.ci_low < row.tost_low and row.tost_high < row.ci_high
    from surprise_lib.analysis import report

    shown = report.interval(row)
    assert shown.endswith("(TOST)") and f"{row.tost_low:+.1f}" in shown
    assert (
        "TOST"
        not in report.verdict_table(
            analysis.claims("unused", claim="C2 Student gains", table=table)
        ).loc[("C2 Student gains", "cartpole-polemass", "student"), "difference [CI at the level]"]
    )


def test_claims_names_a_bad_folder_or_claim(tmp_path):
    with pytest.raises(ValueError, match="no such results folder"):
        analysis.claims(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="unknown claim 'C9'.*C1 pair = surprise"):
        analysis.claims(tmp_path, claim="C9")


def test_every_claim_is_well_formed():
    from surprise_lib.envs import EXPERIMENTS

    for c in analysis.CLAIMS:
        assert c.task in EXPERIMENTS, c
        assert c.direction in (-1, 0, 1) and c.margin.value > 0 and c.margin.reason, c
        assert c.claim[:2] in {"C1", "C2", "C3", "C4"} and c.who in {"teacher", "student"}, c
    keys = [(c.claim, c.task, c.who, c.arm_a, c.arm_b) for c in analysis.CLAIMS]
    assert len(keys) == len(set(keys))


def test_code_versions_counts_commits_per_figure(tmp_path):
    cfg = TeachingConfig(experiment="mountaincar-power", epochs=1, batch_size=200)
    assert execute(RunSpec(cfg, "default"), tmp_path).status == "done"
    versions = analysis.code_versions(tmp_path, per="figure").set_index("figure")
    assert versions.loc["Fig. 3", "runs"] == 1 and versions.loc["Fig. 3", "commits"] == 1
    assert versions.loc["Fig. 1", "runs"] == 0
    with pytest.raises(ValueError, match="per must be one of"):
        analysis.code_versions(tmp_path, per="chapter")
    with pytest.raises(ValueError, match="no such results folder"):
        analysis.code_versions(tmp_path / "nowhere")


def test_verdict_table_and_describe_show_the_claims_rows():
    noise = np.random.default_rng(3).normal(0, 1, 6)
    table = pd.concat([
        _runs("mountaincar-power", "ours", 0.9 + 0.01 * noise, "teacher_mean_abs_action"),
        _runs("mountaincar-power", "surprise", 0.5 + 0.01 * noise, "teacher_mean_abs_action"),
    ])  # fmt: skip
    rows = analysis.claims("unused", claim="C3", table=table)
    shown = analysis.verdict_table(rows)
    assert (
        shown.loc[("C3 larger forces", "mountaincar-power", "teacher"), "verdict"] == "reproduced"
    )
    assert shown.iloc[0]["seeds"] == "6 / 6" and shown.iloc[0]["p (Welch)"] == "< 0.001"
    words = analysis.describe(rows)
    assert (
        words.startswith("C3 larger forces, mountaincar-power, teacher") and "reproduced" in words
    )


def test_verdict_tables_split_the_columns_and_name_what_the_rows_share():
    """A chapter shows the claims' rows in two tables that together hold every
    column of :func:`verdict_table`; what all rows share moves to the title."""
    from surprise_lib.analysis.report import VERDICT_PARTS

    noise = np.random.default_rng(3).normal(0, 1, 6)
    table = pd.concat([
        _runs("mountaincar-power", "ours", 50 + noise, "teacher_return"),
        _runs("mountaincar-power", "surprise", 51 + noise[::-1], "teacher_return"),
        _runs("mountaincar-power", "ours", 0.9 + 0.01 * noise, "teacher_mean_abs_action"),
        _runs("mountaincar-power", "surprise", 0.5 + 0.01 * noise, "teacher_mean_abs_action"),
    ])  # fmt: skip
    rows = analysis.claims("unused", claim="C3", table=table)
    one = analysis.verdict_tables(rows, "C3")
    assert [t.caption for t in one] == [
        f"C3 (C3 larger forces, mountaincar-power, teacher): {part}" for part in VERDICT_PARTS
    ]
    assert all(t.data.index.names == ["a vs b"] for t in one)  # a single row keeps its arms
    shown = [c for t in one for c in t.data.columns]
    assert sorted(shown) == sorted(set(analysis.verdict_table(rows).columns) - {"a vs b"})
    assert one[0].data.iloc[0]["seeds"] == "6 / 6" and "nowrap" in one[0].to_html()
    # Two claims on one task and agent: the claims stay in the index.
    alike = analysis.claims("unused", claim="C2 Teachers alike", table=table)
    rows = pd.concat([alike[alike.task == "mountaincar-power"], rows])
    two = analysis.verdict_tables(rows, "Both")
    shared = "mountaincar-power, teacher, ours vs surprise"
    assert two[1].caption == f"Both ({shared}): tests and verdict"
    assert two[1].data.index.names == ["claim"] and len(two[1].data) == 2


def test_claims_follow_a_plan_at_its_last_complete_stage() -> None:
    """A comparison a plan follows is judged on its last complete stage's seeds at
    that look's level: a difference a fixed 5 % test calls significant is not yet
    one at the first look of a five-look plan, and seeds past the stage are left out."""
    from surprise_lib.experiments.sequential import Plan, PlanTest, level

    rng = np.random.default_rng(3)
    rows = []
    for method, shift in (("ours", 1.2), ("surprise", 0.0)):
        for seed in range(13):
            force = shift + rng.standard_normal()
            rows.append(dict(experiment="mountaincar-power", method=method, variant="default",
                             seed=seed, epoch=0, teacher_mean_abs_action=force))  # fmt: skip
    table = pd.DataFrame(rows)
    test = PlanTest("C3", "force", "teacher", "teacher_mean_abs_action", "ours", "surprise",
                    direction="greater", margin=0.1, primary=True)  # fmt: skip
    plan = Plan("mountaincar-power", (test,), stage_size=10, max_seeds=50)
    fixed = analysis.claims("unused", claim="C3", table=table).iloc[0]
    (staged,) = analysis.claims("unused", claim="C3", table=table, plans=[plan]).itertuples()
    assert (fixed.n_a, fixed.stage, fixed.verdict) == (13, "", "reproduced")
    assert (staged.n_a, staged.stage, staged.verdict) == (10, "1 of 5", "inconclusive")
    assert staged.level == pytest.approx(level(plan, 1)) and staged.level < 1e-5
    assert not fixed.final and not staged.final  # four more stages to come
    short = Plan("mountaincar-power", (test,), stage_size=10, max_seeds=10)
    assert analysis.claims("unused", claim="C3", table=table, plans=[short]).iloc[0].final


def test_a_comparison_no_plan_test_follows_is_read_at_the_plans_stage_but_at_5_percent():
    """The Student row of a plan that tests only Teachers: its arms' seeds grow
    with the plan's stages, so it is read at the last complete stage (seeds
    past it are left out), at the fixed level, and marked as not registered."""
    from surprise_lib.experiments.sequential import Plan, PlanTest

    rng = np.random.default_rng(4)
    rows = [
        dict(
            experiment="mountaincar-power",
            method=method,
            variant="default",
            seed=seed,
            epoch=0,
            student_return=rng.normal(loc, 1.0),
            teacher_mean_abs_action=rng.normal(0.5, 0.1),
        )
        for method, loc in (("ours", 30.0), ("surprise", 0.0))
        for seed in range(13)
    ]
    table = pd.DataFrame(rows)
    test = PlanTest("C3", "force", "teacher", "teacher_mean_abs_action", "ours", "surprise",
                    direction="greater", margin=0.1, primary=True)  # fmt: skip
    plan = Plan("mountaincar-power", (test,), stage_size=10, max_seeds=50)
    student, teacher = (analysis.claims("unused", claim=claim, table=table, plans=[plan]).iloc[0]
                        for claim in ("C2 Students alike", "C3"))  # fmt: skip
    assert (student.n_a, student.stage, student.level) == (10, "1 of 5", 0.05)
    assert not student.registered and teacher.registered
    assert student.verdict == "contradicted"  # 30 apart, beyond the margin of 10
    shown = analysis.verdict_table(pd.DataFrame([student, teacher]))
    assert shown["plan stage (level)"].str.contains("not a plan test").sum() == 1


def test_finding_vimes_sparse_reward_is_judged_by_fishers_exact_test():
    from scipy.stats import fisher_exact

    def runs(method, found):
        # A run "finds" the reward once an epoch's success rate is above 0.
        return pd.DataFrame([
            {"experiment": "halfcheetah", "method": method, "variant": "vime-reward",
             "seed": seed, "run": f"{method}/{seed}", "epoch": epoch,
             "teacher_success_rate": 0.2 if hit and epoch >= 1 else 0.0}
            for seed, hit in enumerate(found) for epoch in range(4)
        ])  # fmt: skip

    table = pd.concat([runs("surprise", [1, 1, 1, 1, 0]), runs("trpo", [0, 0, 0, 0, 0])])
    rows = analysis.claims("unused", claim="C1 baselines fail", table=table)
    row = rows[(rows.arm_a == "surprise/vime-reward") & (rows.arm_b == "trpo/vime-reward")]
    row = row.iloc[0]
    assert row.test == "Fisher exact" and (row.mean_a, row.mean_b) == (0.8, 0.0)
    assert row.p_value == pytest.approx(fisher_exact([[4, 1], [0, 5]]).pvalue)
    assert row.verdict == "reproduced"
    # Newcombe's interval of the difference of shares, not Welch's: it stays an
    # interval, inside [-1, 1], when the arms agree within themselves.
    assert 0 < row.ci_low < 0.8 < row.ci_high <= 1
    assert row.ci_low < row.tost_low < row.tost_high <= row.ci_high
    everyone = pd.concat([runs("surprise", [1] * 5), runs("trpo", [0] * 5)])
    rows = analysis.claims("unused", claim="C1 baselines fail", table=everyone)
    row = rows[(rows.arm_a == "surprise/vime-reward") & (rows.arm_b == "trpo/vime-reward")]
    assert row.iloc[0].ci_low == pytest.approx(0.3855, abs=1e-4)  # 5/5 against 0/5
    assert row.iloc[0].ci_high == pytest.approx(1.0)
    # Both arms always find it, but 2 seeds cannot show the shares alike: TOST
    # on the shares, not a t-test on two constant arms, which read "equivalent".
    few = pd.concat([runs("surprise", [1] * 5), runs("ppo", [1] * 2)])
    rows = analysis.claims("unused", claim="C1 baselines fail", table=few)
    row = rows[(rows.arm_a == "surprise/vime-reward") & (rows.arm_b == "ppo/vime-reward")]
    assert row.iloc[0].verdict == "inconclusive" and row.iloc[0].p_tost > 0.5


def test_titled_tables_carry_their_caption_and_plain_numbers() -> None:
    frame = pd.DataFrame(
        {0.005: [113.456, np.nan], 0.05: [2.0, 12345.6]},
        index=pd.Index([0.001, 0.01], name="eta0_T"),
    )
    html = analysis.titled(frame, "Final Student return").to_html()
    assert "<caption>Final Student return</caption>" in html
    for shown in ("113.5", "12346", "0.005", "0.001", "–", ">2<"):
        assert shown in html, shown
    styled = analysis.titled(frame.style.format("{:.1f}"), "As styled").to_html()
    assert "<caption>As styled</caption>" in styled and "113.5" in styled


def test_claims_reads_a_folder_of_plans_and_names_a_bad_one(tmp_path: Path) -> None:
    """``plans`` may be the plans folder itself; anything that is not a plan is
    refused by name instead of failing deep inside."""
    from surprise_lib.experiments.sweeps import load_plans

    plans_dir = Path(__file__).parents[1] / "plans"
    table = pd.concat([
        _runs("mountaincar-power", m, 0.5 + 0.01 * np.arange(12), "teacher_mean_abs_action")
        for m in ("ours", "surprise")
    ])  # fmt: skip
    by_folder = analysis.claims("unused", claim="C3", table=table, plans=plans_dir)
    by_list = analysis.claims("unused", claim="C3", table=table, plans=load_plans(plans_dir))
    pd.testing.assert_frame_equal(by_folder, by_list)
    assert by_folder.iloc[0].stage == "1 of 5"
    with pytest.raises(TypeError, match="plans must be a folder of plan files.*'C3'"):
        analysis.claims("unused", claim="C3", table=table, plans=["C3"])
    with pytest.raises(ValueError, match="no plans folder"):
        analysis.claims("unused", claim="C3", table=table, plans=tmp_path / "none")


def _rows(verdicts: list[tuple[str, str, str]]) -> pd.DataFrame:
    """Claims rows (claim, expected, verdict) with the other columns the report reads."""
    return pd.DataFrame(
        [
            {"claim": c, "expected": e, "verdict": v, "task": f"t{i}", "who": "teacher",
             "arm_a": "ours", "arm_b": "trpo"}
            for i, (c, e, v) in enumerate(verdicts)
        ]
    )  # fmt: skip


def test_summary_lines_say_what_each_claim_comes_to() -> None:
    from surprise_lib.analysis import report

    rows = _rows([
        ("C1 baselines fail", "a > b", "reproduced"),
        ("C1 pair = surprise", "|a - b| < 10", "contradicted"),
        ("C2 Student gains", "a > b", "equivalent"),  # an effect of the margin ruled out
        ("C3 larger forces", "a > b", "inconclusive"),
        ("C4 heavier weight", "a > b", "reproduced"),
    ])  # fmt: skip
    c1, c2, c3, c4 = report.summary_lines(rows)
    assert c1.startswith("**C1 holds in part.**")
    assert "2 comparisons: 1 for, 1 against, 0 open" in c1
    assert "for: t0 (teacher, ours vs trpo)" in c1 and "against: t1 (teacher" in c1
    assert c2.startswith("**C2 does not hold.**") and "1 comparison:" in c2
    assert c3.startswith("**C3 undecided.**") and "0 for, 0 against, 1 open" in c3
    assert c4.startswith("**C4 holds.**")
    assert report.support(rows.iloc[1]) == "against"
    assert report.support(_rows([("C1", "|a - b| < 1", "equivalent")]).iloc[0]) == "for"


def test_rule_readings_show_only_the_rows_a_rule_changes() -> None:
    from surprise_lib.analysis import amendments

    base = {"claim": "C2 Student gains", "task": "cartpole-polemass", "who": "student",
            "arm_a": "ours", "arm_b": "surprise", "n_a": 70, "stage": "7 of 10",
            "level": 0.0123, "p_welch": 0.74, "p_tost": 0.0096}  # fmt: skip
    same = {**base, "task": "cartpole-xlimit"}
    amended = pd.DataFrame([{**base, "verdict": "equivalent"}, {**same, "verdict": "equivalent"}])
    registered = pd.DataFrame([{**base, "verdict": "inconclusive"},
                               {**same, "verdict": "equivalent"}])  # fmt: skip
    shown = amendments.rule_readings(amended, registered)
    assert len(shown) == 1 and "cartpole-polemass" in shown.comparison.iloc[0]
    assert shown["as registered: verdict"].iloc[0] == "inconclusive"
    assert shown["as amended: verdict"].iloc[0] == "equivalent"
    assert shown["as amended: stage (level)"].iloc[0] == "7 of 10 (0.012)"
    assert amendments.rule_readings(amended, amended).empty


def test_runs_at_counts_what_existed_at_a_moment() -> None:
    from surprise_lib.analysis import amendments
    from surprise_lib.experiments.sequential import Plan, PlanTest

    test = PlanTest("C2", "t", "student", "student_return", "ours", "surprise",
                    direction="greater", margin=5.0, primary=True)  # fmt: skip
    plan = Plan("mountaincar-power", (test,), stage_size=10, max_seeds=20, name="p")
    finished = pd.DataFrame({
        "experiment": ["mountaincar-power"] * 4 + ["cartpole"],
        "method": ["ours", "ours", "surprise", "ours", "ours"],
        "variant": ["default"] * 5, "seed": [3, 10, 11, 12, 10],
        "updated": ["2026-12-18T06:00:00+00:00", "2026-12-18T06:30:00+00:00",
                    "2026-12-18T06:40:00+00:00", "2026-12-18T07:00:00+00:00",
                    "2026-12-18T06:00:00+00:00"],
    })  # fmt: skip
    row = amendments.runs_at(finished, "2026-12-18T06:41:31Z", [plan]).iloc[0]
    assert (row["stage-1 runs"], row["later runs"]) == (1, 2)
    assert row["later runs, which"] == "ours/default seed 10, surprise/default seed 11"


def test_a_plan_that_compares_with_others_runs_does_not_claim_them() -> None:
    """The authors'-baseline plans compare with the committed balancing runs
    but run only their baselines: the MountainCar plan's arms stay its own."""
    from surprise_lib.experiments.sweeps import load_sweep

    plan = load_sweep(str(REPO / "plans" / "authors-baselines-mountaincar.toml")).plan
    assert plan.run_arms() == {("trpo", "authors")}
    own = load_sweep(str(REPO / "plans" / "mountaincar.toml")).plan
    assert ("ours", "default") in own.run_arms()


def test_baselines_reading_says_whether_the_authors_way_baselines_fail() -> None:
    from surprise_lib.analysis import report

    def row(task, a, b, verdict, mean_b, n_b=20):
        return {"task": task, "arm_a": a, "arm_b": b, "verdict": verdict, "mean_b": mean_b,
                "n_b": n_b, "expected": "a > b", "claim": "C1", "who": "teacher"}  # fmt: skip

    authors = pd.DataFrame([
        row("cartpole", "ours", "trpo/authors", "reproduced", 12.5),
        row("cartpole", "surprise", "trpo/authors", "reproduced", 12.5),
        row("mountaincar", "ours", "trpo/authors", "inconclusive", 40.0),
        row("halfcheetah", "ours", "trpo/authors", "inconclusive", float("nan"), n_b=0),
    ])  # fmt: skip
    ours = pd.DataFrame([row("cartpole", "ours", "trpo", "inconclusive", 180.0)])
    text = report.baselines_reading(authors, ours)
    assert "On cartpole, trained the authors' way, they fail: every" in text
    assert (
        "TRPO ends at a late mean return of 12.5 (20 seeds), against 180.0 with the library's"
        in text
    )
    assert "On mountaincar, trained the authors' way, they do not fail" in text
    assert "On halfcheetah the authors'-way baselines have no runs yet." in text
