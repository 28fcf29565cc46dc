"""Pre-registered sequential plans: the boundaries against published values and
a simulation, the decisions on synthetic arms, the plan files and --stage."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from surprise_lib.cli import main
from surprise_lib.experiments.sequential import (
    Plan,
    PlanTest,
    boundaries,
    look,
    missing_seeds,
    seed_ranges,
    stage_seeds,
    standing,
)
from surprise_lib.experiments.sweeps import load_sweep

REPO = Path(__file__).resolve().parents[1]


def test_boundaries_match_published_obrien_fleming_spending_values() -> None:
    # Lan-DeMets O'Brien-Fleming-type spending, five equal looks, two-sided 5 %
    # (the values group-sequential tables list).
    published = [4.877, 3.357, 2.680, 2.290, 2.031]
    np.testing.assert_allclose(boundaries(np.arange(1, 6) / 5), published, atol=1e-3)
    # One look is a plain two-sided 5 % test.
    np.testing.assert_allclose(boundaries([1.0]), [1.959964], atol=1e-5)


@pytest.mark.parametrize("fractions", [[0.3, 0.6, 0.9, 1.0], [0.1 * k for k in range(1, 11)]])
def test_boundaries_keep_the_overall_error_at_alpha(fractions) -> None:
    """Brownian motion without drift crosses some boundary 5 % of the time."""
    c = boundaries(fractions)
    t = np.asarray(fractions)
    rng = np.random.default_rng(1)
    steps = rng.standard_normal((200_000, len(t))) * np.sqrt(np.diff(np.r_[0.0, t]))
    z = np.cumsum(steps, axis=1) / np.sqrt(t)
    crossed = (np.abs(z) >= c).any(axis=1).mean()
    assert abs(crossed - 0.05) < 0.0025  # about five standard errors
    assert np.all(np.diff(c) < 0)  # early looks demand more


def test_bad_fractions_are_refused() -> None:
    with pytest.raises(ValueError, match="increase within"):
        boundaries([0.5, 0.4])
    with pytest.raises(ValueError, match="alpha"):
        boundaries([1.0], alpha=1.5)


def _table(a: list[float], b: list[float], column: str = "student_return") -> pd.DataFrame:
    rows = []
    for method, values in (("ours", a), ("surprise", b)):
        for seed, v in enumerate(values):
            rows.append(dict(experiment="x", method=method, variant="default", seed=seed,
                             epoch=0, **{column: v}))  # fmt: skip
    return pd.DataFrame(rows)


def _plan(kind="difference", **more) -> Plan:
    more.setdefault("margin", 5.0)
    test = PlanTest("C2", "t", "student", "student_return", "ours", "surprise", kind=kind,
                    primary=True, **more)  # fmt: skip
    return Plan("x", (test,), stage_size=5, max_seeds=10)


def test_look_decides_only_on_complete_stages() -> None:
    plan = _plan(direction="greater")
    assert plan.stages == (5, 10)
    rng = np.random.default_rng(0)
    far = _table(list(100 + rng.standard_normal(10)), list(rng.standard_normal(10)))
    # A hundred standard deviations apart: the first look already decides, and
    # the plan stops there although stage 2's seeds exist too.
    row = look(plan, far).iloc[0]
    assert (row.stage, row.n_a, row.decision) == (1, 5, "reproduced")
    # Nine seeds of one arm: only stage 1 is complete, and only its seeds count.
    other = np.random.default_rng(5)
    close = _table(list(0.5 + other.standard_normal(10)), list(other.standard_normal(10)))
    row = look(plan, close[~((close.method == "ours") & (close.seed == 9))]).iloc[0]
    assert (row.stage, row.n_a, row.n_b) == (1, 5, 5)
    # The other direction is a contradiction.
    row = look(_plan(direction="less"), far).iloc[0]
    assert row.decision == "contradicted"
    # No difference shown at the last stage: inconclusive (or equivalent, when
    # the margin is wide enough); before it: continue.
    same = _table(list(rng.standard_normal(10)), list(rng.standard_normal(10)))
    narrow = _plan(direction="greater", margin=0.01)
    assert look(narrow, same).iloc[0].decision == "inconclusive"
    assert look(narrow, same[same.seed < 5]).iloc[0].decision == "continue"
    assert look(_plan(direction="greater", margin=5.0), same).iloc[0].decision == "equivalent"


def test_missing_seeds_name_what_a_stage_still_needs() -> None:
    plan = _plan(direction="greater")
    table = _table([0.0] * 7, [0.0] * 10)
    partial = table[~((table.method == "surprise") & table.seed.isin([2, 3]))]
    assert missing_seeds(plan, partial, 1) == {"surprise/default": (2, 3)}
    assert missing_seeds(plan, partial, 2) == {
        "ours/default": (7, 8, 9), "surprise/default": (2, 3),
    }  # fmt: skip
    assert missing_seeds(plan, table[table.method == "x"], 1) == {
        "ours/default": (0, 1, 2, 3, 4), "surprise/default": (0, 1, 2, 3, 4),
    }  # fmt: skip
    assert missing_seeds(plan, table, 1) == {}
    with pytest.raises(ValueError, match="stage must be 1 .. 2; got 3"):
        missing_seeds(plan, table, 3)
    where = standing(plan, partial)
    assert (where.stage, where.next_stage, where.decision) == (0, 1, "continue")
    assert where.needs() == "surprise/default seeds 2-3"
    done = standing(plan, _table([0.0] * 10, [0.0] * 10))  # decided at stage 1
    assert (done.stage, done.seeds_per_arm, done.decision) == (1, 5, "equivalent")
    assert done.next_stage is None and done.missing == {}
    assert seed_ranges([5, 0, 1, 2, 7, 8]) == "0-2, 5, 7-8" and seed_ranges(()) == ""


def test_a_plan_is_read_at_its_first_deciding_look() -> None:
    """Stages run past the look that decided (ahead of it, or by hand) change
    nothing: a difference that the first look shows, and that later seeds
    would wash out, stays decided at stage 1; without a crossing the plan is
    read at its last complete stage."""
    from surprise_lib.experiments.sequential import stopping_stage

    plan = _plan(direction="greater")
    first = list(50 + np.arange(5.0)) + [-50.0 + s for s in range(5)]
    other = list(np.arange(5.0)) + list(np.arange(5.0))
    table = _table(first, other)
    assert stopping_stage(plan, table) == (1, 5)
    row = look(plan, table).iloc[0]
    assert (row.stage, row.decision) == (1, "reproduced")
    # Two arms alike, with a margin too narrow to show it: read at stage 2.
    flat = _table(list(np.arange(10.0)), list(np.arange(10.0)))
    assert stopping_stage(_plan(direction="greater", margin=0.01), flat) == (2, 10)


def test_a_plan_has_stopped_once_its_primary_test_is_decided_or_its_seeds_are_all_in() -> None:
    from surprise_lib.experiments.sequential import stopping

    plan = _plan(direction="greater", margin=0.01)
    apart = _table(list(50 + np.arange(10.0)), list(np.arange(10.0)))
    assert stopping(plan, apart) == (1, 5, True)  # decided at its first look
    flat = _table(list(np.arange(10.0)), list(np.arange(10.0)))
    assert stopping(plan, flat[flat.seed < 5]) == (1, 5, False)  # stage 2 still to run
    assert stopping(plan, flat) == (2, 10, True)  # undecided, but no seeds left to add
    assert stopping(plan, flat[flat.seed < 3]) == (0, 0, False)
    for table in (apart, flat, flat[flat.seed < 5]):  # as the plan's standing reads it
        assert stopping(plan, table)[2] == (standing(plan, table).next_stage is None)


def test_equivalence_needs_both_one_sided_tests() -> None:
    rng = np.random.default_rng(2)
    a, b = list(rng.normal(0, 1, 10)), list(rng.normal(0, 1, 10))
    assert look(_plan("equivalence", margin=5.0), _table(a, b)).iloc[0].decision == "equivalent"
    # A margin far inside the spread cannot show sameness.
    row = look(_plan("equivalence", margin=0.01), _table(a, b)).iloc[0]
    assert row.decision == "inconclusive" and row.tost_p > 0.05


def test_plan_checks_its_fields() -> None:
    with pytest.raises(ValueError, match="direction"):
        _plan(direction="bigger")
    with pytest.raises(ValueError, match="margin"):
        _plan("equivalence", margin=0.0)
    with pytest.raises(ValueError, match="exactly one primary"):
        Plan("x", (), stage_size=5, max_seeds=10)
    with pytest.raises(ValueError, match="stage must be"):
        stage_seeds(_plan(direction="greater"), 3)


def test_plan_margins_are_the_claims_margins() -> None:
    """A plan and the claims table judge sameness with the same margin."""
    from surprise_lib.analysis.verdicts import CLAIMS

    for path in sorted((REPO / "plans").glob("*.toml")):
        plan = load_sweep(str(path)).plan
        for test in plan.tests:
            (found,) = [c for c in CLAIMS if c.task == plan.experiment
                        and c.statistic == test.statistic and c.arm("a") == test.arms()[0]
                        and c.arm("b") == test.arms()[1]]  # fmt: skip
            assert found.margin.value == test.margin, (path.name, test.label)
            assert found.direction == test.sign, (path.name, test.label)


def test_committed_plans_load_and_stage_their_seeds() -> None:
    files = sorted((REPO / "plans").glob("*.toml"))
    assert len(files) >= 4
    for path in files:
        sweep = load_sweep(str(path))
        plan = sweep.plan
        assert plan is not None and plan.registered
        assert sweep.seeds == tuple(range(plan.max_seeds))
        if len(plan.stages) > 1:
            want = tuple(range(min(2 * plan.stage_size, plan.max_seeds)))
            assert stage_seeds(plan, 2) == want
        sweep.runs(stage_seeds(plan, 1))  # every configuration is valid


def test_sweep_stage_flag(tmp_path: Path, capsys) -> None:
    plan = REPO / "plans" / "cartpole-polemass.toml"
    assert main(["sweep", str(plan), "--stage", "2", "--dry-run", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "seed19" in out and "seed20" not in out and "40 runs" in out
    assert main(["sweep", "smoke", "--stage", "1", "--dry-run"]) == 2
    assert "needs a sweep with a [plan]" in capsys.readouterr().err
    assert main(["sweep", str(plan), "--stage", "1", "--seeds", "3", "--dry-run"]) == 2


def test_plan_command_says_which_seeds_the_next_stage_needs(tmp_path: Path, capsys) -> None:
    """Committed runs of the head-angle plan, some left out: the command names
    the missing seeds per arm and the command that runs them."""
    import shutil

    kept = {"ours": range(3), "surprise": range(5)}
    for method, seeds in kept.items():
        for seed in seeds:
            part = Path("halfcheetah-headangle") / method / "default" / f"seed{seed}"
            shutil.copytree(REPO / "results" / part, tmp_path / part,
                            ignore=shutil.ignore_patterns("policies"))  # fmt: skip
    plan = REPO / "plans" / "halfcheetah-headangle.toml"
    assert main(["plan", str(plan), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "stage 1 still needs: ours/default seeds 3-9; surprise/default seeds 5-9" in out
    assert f"next: surprise-lib sweep {plan} --stage 1 --out {tmp_path}" in out
    # The commits that made the copied runs, the latest last: the next stage's.
    starts = {}
    for manifest in tmp_path.glob("halfcheetah-headangle/*/default/seed*/manifest.json"):
        m = json.loads(manifest.read_text())
        starts[m["git_commit"][:12]] = max(starts.get(m["git_commit"][:12], ""), m["started"])
    latest = max(starts, key=starts.get)
    assert f"run the next stage from {latest}, the latest" in out
    assert all(f"{c} (" in out for c in starts)


def test_the_rule_as_first_registered_and_as_amended() -> None:
    """Same data, two rules: under the amended rule a difference test can end
    equivalent and TOST runs at the two-sided level; under the rule the first
    plans were registered with, a difference test ends only by crossing and
    TOST runs at the one-sided level."""
    from dataclasses import replace

    from surprise_lib.core.stats import decide

    # Two arms alike and tight: TOST passes, Welch does not cross.
    rng = np.random.default_rng(3)
    alike = _table(list(rng.normal(0, 0.2, 10)), list(rng.normal(0, 0.2, 10)))
    first = replace(_plan(direction="greater"), name="plan-cartpole-polemass")
    later = replace(first, name="plan-cartpole")  # registered under the amended rule
    assert look(first, alike).iloc[-1].decision == "equivalent"
    assert look(first, alike, rule="registered").iloc[-1].decision == "inconclusive"
    assert look(later, alike, rule="registered").iloc[-1].decision == "equivalent"
    assert first.rule("registered") == "registered" and later.rule("registered") == "amended"
    # A sameness: crossing is checked first, and TOST needs half the level.
    assert decide(0, 1.0, 0.01, 0.001, 0.05, "registered") == "contradicted"
    assert decide(0, 1.0, 0.01, 0.001, 0.05) == "equivalent"
    assert decide(0, 0.1, 0.5, 0.03, 0.05, "registered") == "inconclusive"
    assert decide(0, 0.1, 0.5, 0.02, 0.05, "registered") == "equivalent"
    assert decide(1, 2.0, 0.01, 0.5, 0.05, "registered") == "reproduced"
    assert decide(1, 0.1, 0.5, 0.001, 0.05, "registered") == "inconclusive"
    with pytest.raises(ValueError, match="rule must be one of"):
        decide(1, 0.1, 0.5, 0.001, 0.05, "first")
    with pytest.raises(ValueError, match="rule"):
        first.rule("first")


def test_the_first_rule_plans_are_those_of_the_registration_commit() -> None:
    """FIRST_RULE_PLANS names exactly the plans of commit 5edce70, read from git
    where the history is there (a source download has none)."""
    import subprocess
    import tomllib

    from surprise_lib.experiments.sequential import FIRST_RULE_PLANS

    listed = subprocess.run(
        ["git", "-C", str(REPO), "show", "--name-only", "--format=", "5edce70", "--", "plans"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    if listed.returncode != 0:
        pytest.skip("no git history here")
    names = set()
    for path in listed.stdout.split():
        if path.endswith(".toml"):
            text = subprocess.run(
                ["git", "-C", str(REPO), "show", f"5edce70:{path}"],
                capture_output=True, text=True, check=True,
            ).stdout  # fmt: skip
            names.add(tomllib.loads(text)["name"])
    assert names == FIRST_RULE_PLANS


def test_last_look_reads_the_seeds_past_the_stopping_look() -> None:
    """A plan that stopped at stage 1 is still read at stage 2 by last_look."""
    from surprise_lib.experiments.sequential import last_look

    plan = _plan(direction="greater")
    rng = np.random.default_rng(0)
    far = _table(list(100 + rng.standard_normal(10)), list(rng.standard_normal(10)))
    assert look(plan, far).iloc[0].stage == 1
    row = last_look(plan, far).iloc[0]
    assert (row.stage, row.n_a, row.decision) == (2, 10, "reproduced")
    assert last_look(plan, far.iloc[:0]).iloc[0].decision == "continue"
