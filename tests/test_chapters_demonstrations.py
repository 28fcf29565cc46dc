"""The sentences chapter 10 reads off its tables (surprise_lib.chapters.demonstrations),
on small synthetic tables: the words of each branch, the numbers and their minus
signs, the cases without runs, with one seed, singular and plural."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from surprise_lib.chapters import demonstrations as d
from surprise_lib.core.stats import Comparison


def comparison(difference: float, p: float, n_a: int = 10, n_b: int = 10, mean_b: float = 0.9):
    return Comparison(
        mean_a=mean_b + difference, std_a=0.1, n_a=n_a, mean_b=mean_b, std_b=0.1, n_b=n_b,
        difference=difference, low=difference - 0.1, high=difference + 0.1, p_value=p,
    )  # fmt: skip


def test_number_words_signs_and_p_values():
    assert d.count(0) == "none" and d.count(4) == "four" and d.count(10) == "ten"
    assert d.count(11) == "11"
    assert d.TIMES[1] == "once" and d.TIMES[2] == "twice" and d.TIMES[3] == "three times"
    assert d.TIMES[12] == "12 times"
    assert d.signed(-0.1234) == "−0.123" and d.signed(0.05, 2) == "+0.05"
    assert d.p_is(0.0004) == "p < 0.001" and d.p_is(0.0456) == "p = 0.046"
    assert d.p_is(math.nan) == "too few seeds for a p-value"


def episodes(force_o: float, force_s: float, reached_o=(1, 1, 1), steps_o=(90, 100, 120)):
    rows = []
    for method, force, hits, steps in [
        ("ours", force_o, reached_o, steps_o),
        ("surprise", force_s, (1, 1, 1), (300, 320, 380)),
    ]:
        for epoch in (0, 100):
            for k in range(3):
                rows.append(
                    {"method": method, "epoch": epoch, "steps": steps[k] if epoch else 500,
                     "reached": bool(hits[k]) if epoch else False, "mean_abs_force": force}
                )  # fmt: skip
    return pd.DataFrame(rows)


def test_one_seed_reads_each_epoch_after_the_first():
    text = d.one_seed_reading(episodes(0.77, 0.91))
    assert "epoch 0" not in text
    assert text.startswith("By epoch 100, both reach the flag in every replayed episode")
    assert "the balancing one sooner" in text
    assert "surprise-maximising Teacher uses the larger forces (0.91 against 0.77)" in text
    assert "the opposite of the paper's figure" in text


def test_one_seed_with_the_paper_and_with_failures():
    text = d.one_seed_reading(episodes(0.95, 0.80, reached_o=(1, 0, 0)))
    assert "balancing Teacher reaches the flag in 33 % of the replayed episodes" in text
    assert "surprise-maximising one in every replayed episode" in text
    assert "balancing Teacher uses the larger forces (0.95 against 0.80)." in text
    assert "opposite" not in text
    assert "about the same forces (0.80 and 0.81)" in d.one_seed_reading(episodes(0.80, 0.81))
    assert d.one_seed_reading(episodes(0.8, 0.8).query("method == 'ours'")) == ""


def replay_summary(ours: list[float], surprise: list[float], spread_o=(0.2, 0.3)) -> pd.DataFrame:
    index = pd.MultiIndex.from_product(
        [["ours", "surprise"], [0, 100, 200]], names=["method", "epoch"]
    )
    return pd.DataFrame(
        {"reached": [0, 0.6, 0.4, 0, 1, 1], "force_mean": [0.6, *ours, 0.6, *surprise],
         "force_std": [0.1, *spread_o, 0.1, 0.1, 0.1]}, index=index,
    )  # fmt: skip


def test_replays_reading_both_ways():
    text = d.replays_reading(replay_summary([0.76, 0.75], [0.81, 0.88]))
    assert "surprise-maximising snapshots reach the flag in every replayed episode" in text
    assert "balancing ones in 40 % of the replayed episodes." in text
    assert "is lower at epochs 100 and 200 than the surprise maximiser's" in text
    assert "spread across seeds wider at epochs 100 and 200." in text
    assert text.endswith("The replays already point away from C3.")
    mixed = d.replays_reading(replay_summary([0.85, 0.95], [0.81, 0.88], spread_o=(0.05, 0.2)))
    assert "lower" not in mixed.split("spread")[0] and "higher at epochs 100 and 200" in mixed
    assert "narrower at epoch 100, wider at epoch 200" in mixed
    assert mixed.endswith("At the end they go C3's way.")


def curve(means: list[float], stds: list[float]) -> pd.DataFrame:
    return pd.DataFrame({"mean": means, "std": stds}, index=pd.Index([0, 50, 199], name="epoch"))


def test_curve_reading_words_and_spread():
    text = d.curve_reading(curve([0.62, 0.71, 0.75], [0.01, 0.05, 0.24]),
                           curve([0.62, 0.72, 0.88], [0.01, 0.05, 0.08]), base=0.631)  # fmt: skip
    assert text.startswith("At epoch 50 the two Teachers push about equally hard (0.71 and 0.72).")
    assert "surprise-maximising Teacher is at 0.88 and the balancing one at 0.75, with" in text
    assert text.endswith("a spread about three times as wide.")
    low = d.curve_reading(curve([0.62, 0.80, 0.65], [0.0, 0.05, 0.16]),
                          curve([0.62, 0.70, 0.90], [0.0, 0.05, 0.08]), base=0.631)  # fmt: skip
    assert "the balancing Teacher already pushes harder" in low
    assert "0.65, about the untrained level, with a spread about twice as wide." in low
    same = d.curve_reading(curve([0.6, 0.7, 0.9], [0, 0.1, 0.1]),
                           curve([0.6, 0.8, 0.9], [0, 0.1, 0.0]), base=0.631)  # fmt: skip
    assert "surprise-maximising Teacher already pushes harder" in same
    assert same.endswith("a similar spread.")  # one seed: no spread to compare against
    assert "a narrower spread" in d.curve_reading(
        curve([0.6, 0.7, 0.9], [0, 0.1, 0.01]), curve([0.6, 0.7, 0.9], [0, 0.1, 0.1]), base=0.6
    )


def plan_row(verdict: str, difference: float = -0.091) -> pd.Series:
    return pd.Series({"n_a": 30, "difference": difference, "p_welch": 0.0123, "level": 0.0158,
                      "verdict": verdict, "stage": 3})  # fmt: skip


def test_plan_reading_verdicts_and_stages():
    stages = pd.DataFrame({"decision": ["continue", "continue", "stop"]}, index=[1, 2, 3])
    text = d.plan_reading(plan_row("contradicted"), stages)
    assert text.startswith("At its last look the plan holds 30 seeds per arm")
    assert "difference of −0.091 (balancing minus surprise-maximising), p = 0.012" in text
    assert "level of 0.016." in text
    assert "**contradicted**: the balancing Teacher demonstrates smaller forces" in text
    assert text.endswith("not larger ones, decided at stage 3.")
    going = d.plan_reading(plan_row("inconclusive", 0.02), stages.assign(decision="continue"))
    assert "difference of +0.020" in going
    assert going.endswith("the seeds do not decide it; no look has ended the plan.")


def post(never_a: int, never_b: int, p_welch: float) -> SimpleNamespace:
    return SimpleNamespace(n_a=20, n_b=20, earned_within=20, never_a=never_a, never_b=never_b,
                           mean_a=0.874, mean_b=0.886, difference=-0.012, p_welch=p_welch,
                           p_mann_whitney=0.31)  # fmt: skip


def test_post_hoc_reading_branches():
    text = d.post_hoc_reading(post(8, 1, 0.62))
    assert text.startswith(
        "In their last 20 epochs, 8 of the 20 balancing Teachers earn no reward,"
    )
    assert "against 1 of the 20 surprise maximisers." in text
    assert "push 0.874 on average and the surprise maximisers 0.886, a difference of −0.012" in text
    assert "(p = 0.620); on all seeds Mann–Whitney's p is 0.31." in text
    assert "verdict comes from the Teachers that fail" in text
    assert "1 of the 20 balancing Teachers earns no reward" in d.post_hoc_reading(post(1, 1, 0.6))
    assert "does not fail more often" in d.post_hoc_reading(post(1, 1, 0.6))
    assert "differ among the successful Teachers too" in d.post_hoc_reading(post(8, 1, 0.01))
    assert "too few seeds for a p-value" in d.post_hoc_reading(post(19, 0, math.nan))


def test_split_reading_against_c3_and_the_plan():
    text = d.split_reading(comparison(-0.131, 0.045), comparison(0.012, 0.71, n_a=4),
                           (6, 0), "the authors' model", plan=-0.09)  # fmt: skip
    first, second, third = text.split("\n\n")
    assert first.startswith("With the authors' model, the test over Fig. 3's seeds at a fixed 5 %")
    assert (
        "points against C3: a difference of −0.131, p = 0.045, **contradicted**, but only just."
        in first
    )
    assert first.endswith("The plan's last look has the same sign.")
    assert "six of the ten balancing Teachers are not at the flag" in second
    assert "against none of the ten surprise-maximising ones." in second
    assert third.startswith(
        "Among the four balancing and ten surprise-maximising Teachers at the flag"
    )
    assert "push a little harder, far inside the noise: a difference of +0.012, p = 0.710." in third
    assert third.endswith("Both means sit close to the bang-bang ceiling.")


def test_split_reading_other_branches():
    text = d.split_reading(comparison(0.2, 0.001, mean_b=0.5), None, (1, 2), "the book's model")
    assert "points with C3: a difference of +0.200, p = 0.001, **reproduced**." in text
    assert "plan's last look" not in text and "only just" not in text
    assert "Losing the flag does not set the arms apart: one balancing and two" in text
    assert text.endswith("an arm has too few seeds to compare.")
    opposite = d.split_reading(comparison(-0.2, 0.3), comparison(-0.1, 0.1, mean_b=0.5),
                               (3, 1), "m", plan=0.05)  # fmt: skip
    assert "**inconclusive**." in opposite and "the opposite sign" in opposite
    assert "a little less hard, within the noise" in opposite and "ceiling" not in opposite
    assert "clearly harder" in d.split_reading(
        comparison(0.1, 0.2), comparison(0.1, 0.01), (0, 0), "m"
    )


def hits(teacher_o: list[bool], student_o: list[bool], teacher_s: list[bool]) -> pd.DataFrame:
    return pd.concat(
        [pd.DataFrame({"method": "ours", "teacher": teacher_o, "student": student_o}),
         pd.DataFrame({"method": "surprise", "teacher": teacher_s, "student": teacher_s})],
        ignore_index=True,
    )  # fmt: skip


def test_success_reading_counts_students_and_intervals():
    four = [True] * 4 + [False] * 6
    text = d.success_reading(hits(four, four, [True] * 10))
    assert text.startswith("Four of ten balancing Teachers still reach the flag late in training,")
    assert "against ten of ten surprise maximisers, and each Student succeeds exactly" in text
    assert "intervals do not overlap: a difference between the methods that the paper" in text
    one_off = four[:-1] + [True]
    mixed = d.success_reading(hits(four, one_off, [True] * 5 + [False] * 5))
    assert "; one of the Students does not succeed exactly when their Teacher does." in mixed
    assert mixed.endswith("The Teachers' two Wilson intervals overlap.")
    assert "; two of the Students do not" in d.success_reading(
        hits(four, [not x for x in four[:2]] + four[2:], [True] * 10)
    )


def test_strip_reading_with_and_without_hollow_points():
    force = pd.Series([0.8, 0.9, 0.37, 0.98, 0.85, 0.96])
    reached = pd.Series([True, True, False, False, True, True])
    method = pd.Series(["ours"] * 4 + ["surprise"] * 2)
    first, second = d.strip_reading(force, reached, method).split("\n\n")
    assert first == (
        "The hollow points spread from 0.37 to 0.98; the filled ones of both arms lie "
        "between 0.80 and 0.96."
    )
    assert second.startswith("Leaving the hollow points out would move the balancing arm's mean")
    assert (
        "from 0.76 to 0.85 and narrow its spread; the surprise-maximising arm's mean is 0.91."
        in second
    )
    assert d.strip_reading(force, reached | True, method).endswith("still reached the flag.")
    assert d.strip_reading(force, reached & False, method).endswith("lost the flag.")
    one_kept = reached & (force != 0.9)  # one filled point left: no mean without hollow
    assert "\n\n" not in d.strip_reading(force, one_kept, method)


def failed(**columns) -> pd.DataFrame:
    base = {"mean_force": [0.0, 0.01, -0.96, 0.1], "mean_abs_force": [0.30, 0.2, 0.96, 0.8],
            "lowest_position": [-0.55, -0.58, -1.2, -0.75],
            "highest_position": [-0.47, -0.5, -0.6, -0.1],
            "sigma_T": [0.33, 0.1, 0.5, 0.9], "C3 statistic": [0.37, 0.2, 0.98, 0.81],
            "first epoch at flag": [36.0, np.nan, np.nan, np.nan]}  # fmt: skip
    return pd.DataFrame(base | columns, index=pd.Index([0, 6, 9, 5], name="seed"))


def test_failure_kinds_and_reading():
    rows = failed()
    assert list(d.failure_kinds(rows)) == ["still", "still", "one way", "noisy"]
    assert d.failure_kinds(rows.assign(mean_force=0.0, sigma_T=0.7)).loc[9] == "noisy"
    assert d.failure_kinds(rows.assign(sigma_T=0.2)).loc[5] == "wide"  # swings, not noisy
    assert d.failure_kinds(rows.assign(lowest_position=-1.2)).loc[5] == "wide"  # wall to slope
    assert d.failure_kinds(rows.assign(mean_abs_force=0.3, mean_force=-0.3)).loc[9] != "one way"
    text = d.failure_reading(rows)
    assert text.startswith(
        "They do not fail in one way:\n- seed 9 pushes mostly one way;\n- seeds 0 and 6 sit still "
        "near the bottom of the valley;\n- seed 5 stays almost as noisy as the untrained policy."
    )
    assert "One of four had reached the flag earlier in training and stopped going there." in text
    assert text.endswith("Their C3 statistic runs from 0.20 to 0.98.")
    alike = d.failure_reading(failed(sigma_T=[0.1] * 4, highest_position=[-0.5] * 4,
                                     lowest_position=[-0.6] * 4, mean_force=[0.0] * 4))  # fmt: skip
    assert alike.startswith("They fail in one way:\n- seeds 0, 5, 6 and 9 sit still")
    many = pd.concat([rows.iloc[:2]] * 3).set_axis(pd.Index(range(6), name="seed"))
    assert "- six seeds sit still" in d.failure_reading(many)
    assert (
        d.failure_reading(rows.iloc[:0])
        == "Every balancing Teacher still reached the flag: none lost it."
    )
    assert d.failure_kinds(rows.iloc[:0]).empty


def drive(steps: int, stalls: list, wall: bool = False, reached: bool = True, force: float = 0.97):
    return {"steps": steps, "reached": reached, "mean_abs_force": force, "stalls": stalls,
            "wall": wall}  # fmt: skip


def test_two_cars_reading_one_swing_against_two():
    text, phrase = d.two_cars_reading(drive(66, []), drive(160, [(0.2, 82)], wall=True, force=0.93))
    first, second = text.split("\n\n")
    assert first.startswith(
        "In the Teacher's car the policy swings once and reaches the flag after 66"
    )
    assert (
        "the same opening falls short: the first climb stops at position 0.20 at step 82" in first
    )
    assert (
        "the car rolls back into the left wall, and the second climb reaches the flag after 160"
        in first
    )
    assert second.startswith("The mean force is almost the same in both cars (0.97 and 0.93).")
    assert phrase == "by swinging twice instead of once"
    assert second.endswith(
        "it copes with the weaker car by swinging twice instead of once, not by pushing harder."
    )


def test_two_cars_reading_other_cases():
    text, phrase = d.two_cars_reading(
        drive(70, []), drive(500, [(-0.31, 40)], reached=False, force=0.5)
    )
    assert (
        "position −0.31 at step 40, the car rolls back, and the car does not reach the flag in 500"
        in text
    )
    assert "not the same in both cars (0.97 and 0.50)." in text and "copes" not in text
    same, phrase = d.two_cars_reading(drive(70, [(0.1, 20)]), drive(90, [(0.1, 25)]))
    assert "swings twice" in same and "the policy drives the same way, and the second climb" in same
    assert phrase == "with as many swings"


def cars(student_share: float = 1.0, variants=("default", "book-model")) -> pd.DataFrame:
    rows = []
    for variant in variants:
        for method, steps in [("balancing Teacher", 89), ("surprise-maximising Teacher", 104)]:
            rows.append(
                {
                    "variant": variant,
                    "method": method,
                    "car": "Teacher",
                    "seeds": 4,
                    "episodes at the flag": 1.0,
                    "mean steps": steps,
                    "mean |f|": 0.95,
                }
            )
            rows.append({"variant": variant, "method": method, "car": "Student", "seeds": 4,
                         "episodes at the flag": student_share, "mean steps": 2 * steps - 9,
                         "mean |f|": 0.92})  # fmt: skip
    return pd.DataFrame(rows)


def test_both_cars_reading():
    text = d.both_cars_reading(cars())
    assert text.startswith("Every final snapshot that reaches the flag in the Teacher's car")
    assert "with either method and either model. It takes 1.9 to 1.9 times as many steps" in text
    assert "the mean $|f|$ changes by at most 0.03." in text
    assert "already a good teacher for the weaker car" in text
    one_model = d.both_cars_reading(cars(variants=("default",)))
    assert "either method and this model." in one_model
    partial = d.both_cars_reading(cars(student_share=2 / 3))
    assert "reach it in 67 % to 67 % of the replayed episodes." in partial
    assert "good teacher" not in partial
    assert d.both_cars_reading(cars().iloc[:0]).startswith("No final Teacher reached the flag")


def test_takeaway_follows_the_plan_and_the_post_hoc_reading():
    text = d.takeaway(plan_row("contradicted"), post(8, 1, 0.6))
    assert text.startswith("The paper's claim of larger forces for the weaker car is contradicted")
    assert "smaller, and more of its Teachers never reach the flag." in text
    assert text.endswith("the forces are alike, a reading made after the fact.")
    assert d.takeaway(plan_row("contradicted"), post(1, 1, 0.6)).endswith("are smaller.")
    assert d.takeaway(plan_row("reproduced"), post(8, 1, 0.6)).endswith("are larger.")
    assert "equal within the margin, and more" in d.takeaway(
        plan_row("equivalent"), post(8, 1, 0.6)
    )
    assert d.takeaway(plan_row("inconclusive"), post(0, 1, 0.6)).endswith("these seeds.")


def test_summary_lines():
    models = ("the authors' model", "the book's model")
    text = d.summary_lines(
        plan_row("contradicted"),
        dict(zip(models, (comparison(-0.13, 0.045), comparison(-0.2, 0.0004)), strict=True)),
        dict(zip(models, (comparison(0.01, 0.7), comparison(-0.02, 0.5)), strict=True)),
        dict(zip(models, ((6, 0), (5, 0)), strict=True)),
        ["one way", "still", "noisy"],
    )
    lines = text.split("\n")
    assert len(lines) == 4 and all(line.startswith("- ") for line in lines)
    assert "with the authors' model they are smaller (p = 0.045, **contradicted**)" in lines[0]
    assert "with the book's model they are smaller (p < 0.001, **contradicted**)." in lines[0]
    assert lines[1].startswith(
        "- The pre-registered plan, at 30 seeds per arm with the authors' model, contradicts it"
    )
    assert lines[1].endswith("level of 0.016, **contradicted**. **C3 is not reproduced.**")
    assert "push about equally hard with both methods (p = 0.700 and p = 0.500)." in lines[2]
    assert (
        "six and none with the authors' model; five and none with the book's model, so the gap"
        in lines[3]
    )
    assert lines[3].endswith(
        "Those Teachers push mostly one way, sit still near the bottom of the valley or stay "
        "almost as noisy as the untrained policy."
    )
    other = d.summary_lines(
        plan_row("reproduced", 0.1), {"m": comparison(0.1, 0.01)}, {"m": None}, {"m": (0, 1)}, []
    )
    assert "reproduces it" in other and "not reproduced" not in other
    assert "push differently with both methods (too few seeds)." in other
    assert other.endswith("none and one with m.")
    assert "does not reproduce it" in d.summary_lines(
        plan_row("inconclusive"), {"m": comparison(0.1, 0.3)}, {"m": comparison(0, 0.9)},
        {"m": (1, 1)}, ["wide"],
    ).split("\n")[1]  # fmt: skip


@pytest.mark.parametrize("verdict", ["contradicted", "reproduced", "equivalent", "inconclusive"])
def test_every_verdict_has_words(verdict):
    assert verdict in d.READING and verdict in d.TAKEAWAY
