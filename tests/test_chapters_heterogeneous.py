"""Chapter 9's readings (``surprise_lib.chapters.heterogeneous``) on small
synthetic tables: the words each branch chooses, numbers and minus signs, and
the cases of no runs, one seed and a single item."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from surprise_lib.chapters import heterogeneous as h
from surprise_lib.core.stats import Comparison

NAMES = {"cartpole-xlimit": "short track", "cartpole-polemass": "heavy pole"}
GAINS = "C2 Student gains"


def rows(*specs: dict) -> pd.DataFrame:
    """Claims rows with the columns the readings use; each spec overrides."""
    base = {
        "claim": GAINS, "task": "cartpole-xlimit", "who": "student", "n_a": 10, "n_b": 10,
        "mean_a": 100.0, "sd_a": 80.0, "sd_b": 80.0, "difference": 5.0,
        "verdict": "inconclusive", "stage": "", "registered": False, "final": False,
    }  # fmt: skip
    return pd.DataFrame([{**base, **spec} for spec in specs], columns=list(base))


def comparison(difference: float, p: float, low: float = -1, high: float = 1, n: int = 10):
    return Comparison(0.0, 1.0, n, 0.0, 1.0, n, difference, low, high, p)


def late(values: dict[str, list[float]]) -> pd.Series:
    index = [(m, s) for m, v in values.items() for s in range(len(v))]
    flat = [x for v in values.values() for x in v]
    return pd.Series(flat, index=pd.MultiIndex.from_tuples(index, names=["method", "seed"]))


def test_numbers_and_lists_read_as_the_book_prints_them() -> None:
    assert h.signed(-29.4) == "−29" and "-" not in h.signed(-29.4)
    assert h.signed(11.2) == "+11"
    assert h.signed(-0.26, 1) == "−0.3"
    assert [h.count(k) for k in (0, 1, 10, 12)] == ["none", "one", "ten", "12"]
    assert h.listed([]) == ""
    assert h.listed(["a"]) == "a"
    assert h.listed(["a", "b"]) == "a and b"
    assert h.listed(["a", "b", "c"]) == "a, b and c"
    assert h.seeds_phrase(1, 1) == "one seed per arm"
    assert h.seeds_phrase(10, 10) == "10 seeds per arm"
    assert (
        h.seeds_phrase(10, 8) == "10 seeds of the balancing Teacher and 8 of the surprise maximiser"
    )


def test_flag_table_counts_who_reached_the_flag() -> None:
    teacher = late({"ours": [100, 0, 0], "surprise": [100, 90, 100]})
    student = late({"ours": [100, 50, 0], "surprise": [100, 0, 100]})
    flags = h.flag_table(teacher, student)
    assert flags.loc["ours"].tolist() == [3, 1, 2, 1, 0]
    assert flags.loc["surprise"].tolist() == [3, 3, 2, 0, 1]


MOUNTAINCAR = {"task": "mountaincar-power", "n_a": 50, "n_b": 50}


def test_mountaincar_reading_follows_its_verdict_and_counts() -> None:
    flags = h.flag_table(late({"ours": [0, 100], "surprise": [100, 100]}),
                         late({"ours": [0, 100], "surprise": [100, 100]}))  # fmt: skip
    text = h.mountaincar_reading(
        rows({**MOUNTAINCAR, "difference": -29.0, "verdict": "contradicted"}), flags
    )
    assert "earn less than the surprise-maximising pair, over 50 seeds per arm" in text
    assert "differ by −29 (contradicted as a claim of sameness)" in text
    assert "Fewer balancing Teachers than surprise maximisers" in text
    assert "the Students follow their Teachers: every Student" in text
    same = h.flag_table(late({"ours": [100], "surprise": [100]}),
                        late({"ours": [0], "surprise": [100]}))  # fmt: skip
    text = h.mountaincar_reading(rows({**MOUNTAINCAR, "verdict": "equivalent"}), same)
    assert "earn about as much as" in text and "As many balancing Teachers as" in text
    assert "mostly follow their Teachers, but none reached the flag without them" in text
    assert "stopped one whose Teacher got there" in text
    assert "cannot yet be told apart" in h.mountaincar_reading(rows(MOUNTAINCAR), same)
    ahead = h.flag_table(
        late({"ours": [100], "surprise": [0]}), late({"ours": [100], "surprise": [0]})
    )
    text = h.mountaincar_reading(
        rows({**MOUNTAINCAR, "n_a": 1, "n_b": 1, "difference": 100.0, "verdict": "contradicted"}),
        ahead,
    )
    assert "earn more than the surprise-maximising pair, over one seed per arm" in text
    assert "differ by +100" in text and "More balancing Teachers than surprise maximisers" in text
    assert h.mountaincar_reading(rows(), same).startswith("No MountainCar runs")


def test_cartpole_reading_groups_the_pairs_by_verdict() -> None:
    claims = rows(
        {"verdict": "equivalent", "difference": 11.0},
        {"task": "cartpole-polemass", "verdict": "equivalent", "difference": -6.0},
        {"who": "teacher", "verdict": "contradicted", "difference": 69.0},
        {"who": "teacher", "task": "cartpole-polemass", "difference": 12.0},
    )
    text = h.cartpole_reading(claims, NAMES)
    assert text.startswith("On the cart-pole pairs the seeds spread widely")
    assert (
        "With the short track and the heavy pole the Students are shown alike (+11 and −6)." in text
    )
    assert "With the short track the Teachers differ (+69); with the heavy pole" in text
    assert "the Teachers are not told apart yet (+12)." in text
    narrow = rows({"sd_a": 10.0, "sd_b": 10.0, "verdict": "reproduced"})
    text = h.cartpole_reading(narrow, NAMES)
    assert "spread less widely" in text and "earn more, as the paper reports (+5)" in text
    assert h.cartpole_reading(rows({"task": "mountaincar-power"}), NAMES).startswith("No cart-pole")


CHEETAH = {"task": "halfcheetah-headangle"}


def test_cheetah_reading_and_its_seed_table() -> None:
    students = pd.DataFrame({"ours": [200.0, 1.0, 90.0], "surprise": [150.0, 2.0, 120.0]})
    teachers = pd.DataFrame({"ours": [300.0, 50.0, 300.0], "surprise": [300.0, 300.0, 80.0]})
    table = h.seed_table(students, teachers)
    assert list(table.columns) == [
        "Student of balancing Teacher", "Student of surprise maximiser", "note",
    ]  # fmt: skip
    assert table.note.tolist() == [
        "",
        "both Students failed (below 50); the balancing Teacher never got going (below 100)",
        "the surprise maximiser never got going (below 100)",
    ]
    claims = rows({**CHEETAH, "stage": "1 of 4"}, {**CHEETAH, "who": "teacher"})
    text = h.cheetah_reading(claims, students, table.note)
    assert "10 seeds per arm (the plan's stage 1 of 4) leave both halves open" in text
    assert "ended higher in 1 of the 3 seeds both methods have run; the table marks" in text
    claims = rows({**CHEETAH, "verdict": "reproduced", "n_a": 1, "n_b": 1},
                  {**CHEETAH, "who": "teacher", "verdict": "equivalent"})  # fmt: skip
    one = students.iloc[[1]]
    text = h.cheetah_reading(claims, one, pd.Series([""]))
    assert (
        "at one seed per arm the table above reads the Students' difference as reproduced "
        "and the Teachers' as equivalent." in text
    )
    assert "did not end higher in the one seed both methods have run." in text
    student = {**CHEETAH, "verdict": "reproduced", "n_a": 36, "n_b": 36, "stage": "4 of 4"}
    teacher = {**student, "who": "teacher", "verdict": "contradicted", "difference": 30.9}
    claims = rows(student, teacher)
    text = h.cheetah_reading(claims, students, table.note)
    assert (
        "at 36 seeds per arm (the plan's stage 4 of 4) the table above reads the Students' "
        "difference as reproduced and the Teachers' as contradicted: the balancing Teachers "
        "earn more, where the paper reports Teachers alike." in text
    )
    assert h.cheetah_reading(rows(), students, table.note).startswith("No head-angle seed")


KL = {"book-model": 2.7, "default": 0.001, "authors-fit": 0.00036}


def held(default: tuple[int, int], book: tuple[int, int]) -> dict:
    """(method, variant) → (Teachers at the flag, seeds) for the two models."""
    return {
        ("ours", "default"): (default[0], 10),
        ("surprise", "default"): (default[1], 10),
        ("ours", "book-model"): (book[0], 10),
        ("surprise", "book-model"): (book[1], 10),
    }


def test_model_outcome_names_the_models_that_leave_the_balancing_teacher_behind() -> None:
    text = h.model_outcome(KL, held((4, 10), (5, 10)))
    assert "by three orders of magnitude, its median from 2.7 nats (book's) to 0.001" in text
    assert "but not the outcome" in text and "not the reason for the gap" in text
    assert "with the book's model only" in h.model_outcome(KL, held((10, 10), (5, 10)))
    assert "with the authors' model only" in h.model_outcome(KL, held((4, 10), (10, 10)))
    assert "under neither model" in h.model_outcome(KL, held((10, 9), (10, 10)))
    near = {**KL, "book-model": 0.012}
    assert "by one order of magnitude," in h.model_outcome(near, held((4, 10), (5, 10)))
    assert "changes the Student surprise barely," in h.model_outcome(
        {**KL, "book-model": 0.002}, held((4, 10), (5, 10))
    )


def test_penalty_reading_says_whether_the_penalty_matters() -> None:
    assert h.penalty_reading("$5$", comparison(-60, 0.005)).endswith(
        "still changes what the Teacher does."
    )
    text = h.penalty_reading("$5$", comparison(-6, 0.5))
    assert "a term as small as $5$ nats per step" in text
    assert text.endswith("does not measurably change how the Teachers end.")


def test_failures_reading_in_every_case() -> None:
    nan = math.nan
    assert h.failures_reading(pd.Series([], dtype=float)).startswith("Every balancing Teacher")
    assert h.failures_reading(pd.Series([nan])) == (
        "The one balancing Teacher that failed with the authors' model never found the flag."
    )
    one = h.failures_reading(pd.Series([13.0]), "surprise maximiser", "the code's fitting")
    assert one == (
        "The one surprise maximiser that failed with the code's fitting found the flag in "
        "epoch 13 and lost it."
    )
    mixed = h.failures_reading(pd.Series([nan, nan, nan, nan, 45.0, 36.0]))
    assert mixed == (
        "Of the six balancing Teachers that failed with the authors' model, four never found "
        "the flag and two found it (in epochs 36 and 45) and lost it again."
    )
    assert "all never found the flag." in h.failures_reading(pd.Series([nan, nan]))
    many = h.failures_reading(pd.Series([5.0, 80.0, 12.0, 30.0]))
    assert "all found it (between epochs 5 and 80)" in many


def test_fit_reading_chooses_its_words_from_the_tests() -> None:
    default = comparison(-59.8, 0.005, -89.8, -29.7)
    fitted = comparison(-30.0, 0.138, -70.0, 10.0)
    text = h.fit_reading(KL, fitted, default, 0.66, "Misses.")
    assert "by a further factor of about 3 (a median of 0.00036 nats)" in text
    assert "narrows the gap without closing it. Misses." in text
    assert "is not significant at ten seeds, but its interval holds the −60" in text
    assert "well within chance of their share there (Fisher's exact test, $p = 0.66$)" in text
    wider = comparison(-80.0, 0.001, -95.0, -65.0)
    text = h.fit_reading({**KL, "authors-fit": 0.01}, wider, default, 0.03, "")
    assert "raises the Student surprise by a factor of about 10" in text
    assert "widens the gap without closing it" in text
    assert "is significant at ten seeds, and its interval leaves out the −60" in text
    assert "unlike their share there" in text
    flipped = comparison(20.0, 0.3, -10.0, 50.0)
    text = h.fit_reading(KL, flipped, default, 0.1, "")
    assert "narrows the gap and reverses it" in text
    assert "not significant at ten seeds, and its interval leaves out" in text
    assert "within chance of their" in text and "well within" not in text


def test_model_verdict_in_every_case() -> None:
    over = {"ours": (15, 30), "surprise": (29, 30)}
    gaps = {"default": comparison(-60, 0.005), "book-model": comparison(-50, 0.015),
            "authors-fit": comparison(-30, 0.14)}  # fmt: skip
    text = h.model_verdict(gaps, over)
    assert text.startswith(
        "Over all three settings the balancing Teacher held the flag on 15 of 30"
    )
    assert "and the surprise maximiser on 29 of 30. The gap holds at both settings" in text
    assert text.endswith(
        "though not significantly at ten seeds, with the earlier fitting schedule."
    )
    text = h.model_verdict({**gaps, "authors-fit": comparison(-30, 0.01)}, over)
    assert text.endswith("and it holds as well with the earlier fitting schedule.")
    text = h.model_verdict({**gaps, "book-model": comparison(-5, 0.5)}, over)
    assert "The gap does not hold at both settings of the model," in text
    text = h.model_verdict({**gaps, "authors-fit": comparison(3, 0.8)}, over)
    assert text.endswith("and the earlier fitting schedule points the other way.")


def test_summary_bullets() -> None:
    names = {**NAMES, "halfcheetah-headangle": "cheetah"}
    claims = rows(
        {"verdict": "equivalent", "difference": 11.0},
        {"task": "cartpole-polemass", "verdict": "equivalent", "difference": 6.0},
        {"task": "halfcheetah-headangle", "difference": -41.0},
    )
    text = h.gains_summary(claims, names)
    assert text.startswith("- The balancing Teacher's Students against the surprise maximiser's: ")
    assert "with the short track +11 (equivalent); with the heavy pole +6 (equivalent); " in text
    assert "with the cheetah −41 (inconclusive)." in text
    assert "With the short track and the heavy pole, the Students are shown alike" in text
    assert "With the cheetah, the seeds do not decide it yet" in text
    assert h.gains_summary(rows({"claim": "C2 Teachers alike"}), names).startswith("- No pair")
    text = h.model_summary(KL, held((4, 10), (5, 10)), comparison(-30, 0.14))
    assert "(about 2,700 times larger with the book's sharper model" in text
    assert "but not the MountainCar outcome." in text and text.endswith("points the same way.")
    text = h.model_summary({**KL, "book-model": 0.05}, held((10, 10), (5, 10)), comparison(3, 1))
    assert "(about 50 times larger" in text and "and with it the outcome." in text
    assert text.endswith("points the other way.")


def test_takeaways() -> None:
    claims = rows(
        {"verdict": "equivalent"},
        {"task": "cartpole-polemass", "verdict": "equivalent"},
        {"task": "halfcheetah-headangle", "registered": True},
    )
    names = {**NAMES, "halfcheetah-headangle": "cheetah"}
    assert h.students_takeaway(claims, names) == (
        "On the short track and the heavy pole the balancing Teacher's Students earn about as "
        "much as the surprise maximiser's, not more; on the cheetah the gain is still open, "
        "and a registered plan is adding seeds."
    )
    unplanned = rows({"verdict": "contradicted"}, {"task": "halfcheetah-headangle"})
    assert h.students_takeaway(unplanned, names) == (
        "On the short track the surprise maximiser's Students earn more; on the cheetah the "
        "gain is still open."
    )
    assert h.students_takeaway(rows({"claim": "other"}), names).startswith("No pair's")
    teacher = {**MOUNTAINCAR, "who": "teacher", "claim": "C2 Teachers alike"}
    said = {
        ("contradicted", -30.0): "the penalty costs the Teacher the flag",
        ("contradicted", 30.0): "the penalty helps the Teacher to the flag",
        ("equivalent", 1.0): "both Teachers, and their Students, do alike",
        ("inconclusive", -9.0): "the seeds do not yet say",
    }
    for (verdict, difference), words in said.items():
        text = h.mountaincar_takeaway(
            rows({**teacher, "verdict": verdict, "difference": difference})
        )
        assert text.startswith("On MountainCar's weak engine " + words)
    assert "do not yet say" in h.mountaincar_takeaway(rows())


@pytest.mark.parametrize("k", [2, 5])
def test_counts_in_words_read_in_a_failure_list(k: int) -> None:
    text = h.failures_reading(pd.Series([math.nan] * k))
    assert f"Of the {h.count(k)} balancing Teachers" in text


def test_an_open_comparison_whose_plan_has_stopped_drops_the_yet() -> None:
    finals = [False, True, True, False]
    verdicts = ["inconclusive", "inconclusive", "reproduced", "inconclusive"]
    claims = rows(*({"final": f, "verdict": v} for f, v in zip(finals, verdicts, strict=True)))
    assert h.worded(claims).tolist() == ["inconclusive", "undecided", "reproduced", "inconclusive"]
    assert h.worded(claims.drop(columns="final")).tolist() == verdicts  # no plans read
    done = {"stage": "7 of 10", "final": True}  # stopped early: its primary test decided
    text = h.cartpole_reading(rows(done, {**done, "who": "teacher"}), NAMES)
    assert "the Students are not told apart, and its plan has stopped (+5)" in text
    assert "the Teachers are not told apart, and its plan has stopped (+5)" in text
    assert "yet" not in text
    names = {**NAMES, "halfcheetah-headangle": "cheetah"}
    half = {"task": "halfcheetah-headangle", "stage": "2 of 4", "registered": True}
    claims = rows({**done, "registered": True}, half)
    text = h.gains_summary(claims, names)
    assert "with the short track +5 (inconclusive)" in text  # the table's own word
    assert "With the short track, the seeds do not decide it, and its plan has stopped." in text
    assert "With the cheetah, the seeds do not decide it yet" in text
    assert h.students_takeaway(claims, names) == (
        "On the cheetah the gain is still open, and a registered plan is adding seeds; on the "
        "short track the gain stays open, and its plan has stopped."
    )
    flags = h.flag_table(late({"ours": [100], "surprise": [100]}),
                         late({"ours": [100], "surprise": [100]}))  # fmt: skip
    text = h.mountaincar_reading(rows({**MOUNTAINCAR, **done}), flags)
    assert "cannot be told apart from" in text and "(inconclusive as a claim" in text
    teacher = {**MOUNTAINCAR, **done, "who": "teacher", "claim": "C2 Teachers alike"}
    text = h.mountaincar_takeaway(rows(teacher))
    assert text.startswith("On MountainCar's weak engine the plan has stopped, and its seeds")
    assert "yet" not in text
