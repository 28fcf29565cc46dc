"""Chapter 8's readings, on small synthetic tables: every branch's words, the
formatting of numbers and minus signs, the "no runs yet" and one-seed cases."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from surprise_lib.chapters import identical

INF = np.inf


def _seeds(rows: dict[str, list[tuple]]) -> pd.DataFrame:
    """A table like :func:`identical.late_and_first`'s: per method, one
    ``(first, teacher, student)`` per seed (``first`` None for never)."""
    records = [
        {"method": m, "seed": s, "first": f, "teacher": t, "student": st, "epochs": 200}
        for m, seeds in rows.items()
        for s, (f, t, st) in enumerate(seeds)
    ]
    table = pd.DataFrame(records).set_index(["method", "seed"])
    table["first"] = table["first"].astype("Int64")
    return table


def _claims(verdicts: list[str]) -> pd.DataFrame:
    return pd.DataFrame({"verdict": verdicts, "expected": ["a > b"] * len(verdicts)})


def test_small_words() -> None:
    assert identical.number(4) == "four" and identical.number(0) == "no"
    assert identical.number(np.float64(2)) == "two" and identical.number(12) == "12"
    assert identical.num(-3.456) == "−3.5" and identical.num(2.0) == "2.0"
    assert identical.seeds_words([3]) == "seed 3"
    assert identical.seeds_words([11, 17, 18]) == "seeds 11, 17 and 18"
    assert identical.span(pd.Series([60, 51]), "epoch") == "epochs 51 to 60"
    assert identical.span(pd.Series([517, 517]), "epoch") == "epoch 517"
    assert identical.span(pd.Series([4, 59])) == "4 to 59"


def test_late_and_first_reads_first_reward_and_the_last_twenty_epochs() -> None:
    epochs = np.arange(30)
    rows = []
    for seed, curve in enumerate([np.where(epochs >= 5, 100.0, 0.0), np.zeros(30)]):
        for e in epochs:
            rows.append({"experiment": "mountaincar", "method": "ours", "variant": "default",
                         "seed": seed, "epoch": e, "teacher_return": curve[e],
                         "student_return": curve[e] / 2})  # fmt: skip
    table = identical.late_and_first(pd.DataFrame(rows))
    assert table.loc[("ours", 0), "first"] == 5 and pd.isna(table.loc[("ours", 1), "first"])
    assert table.loc[("ours", 0), "teacher"] == 100.0  # epochs 10-29 all at the flag
    assert table.loc[("ours", 0), "student"] == 50.0
    assert (table.epochs == 30).all()


def test_seed_counts_keeps_whole_numbers_whole() -> None:
    seeds = _seeds({"ours": [(3, 100, 100), (None, 0, 0), (50, 10, 10)]})
    counts = identical.seed_counts(seeds, identical.HELD, "held")
    row = counts.loc["balancing Teacher"]
    assert counts["seeds"].dtype.kind == "i" and row.seeds == 3
    assert row["ever earned reward"] == 2 and row["held"] == 1
    assert row["never earned any"] == 1 and row["median first epoch"] == 26.5


def test_flag_reading_every_branch() -> None:
    assert "No MountainCar runs" in identical.flag_reading(_seeds({"ppo": [(1, 0, 0)]}))
    all_hold = _seeds({"ours": [(3, 100, 99)] * 2, "surprise": [(4, 100, 100)] * 2})
    text = identical.flag_reading(all_hold)
    assert text.startswith("On MountainCar 2 of 2 balancing Teachers hold the flag at the end")
    assert "against 2 of 2 surprise maximisers." in text
    assert "Every balancing Teacher holds it." in text
    assert "lie within 1.0 of each other" in text
    mixed = _seeds({"ours": [(3, 100, 100), (54, 2.5, 0), (None, 0, 0), (None, 0, 30)],
                    "surprise": [(4, 100, 100)]})  # fmt: skip
    text = identical.flag_reading(mixed)
    assert "1 of 4 balancing Teachers" in text and "against 1 of 1 surprise" in text
    assert "one found it and then seldom went back, and two never reached it" in text
    assert "miss the flag altogether" in text
    assert "Not every Student follows its Teacher" in text and "30.0 apart" in text
    lost_only = _seeds({"ours": [(54, 2.5, 2.5)]})
    text = identical.flag_reading(lost_only)
    assert "one found it" in text and "never reached" not in text
    assert "altogether" not in text and "against" not in text


def test_support_words() -> None:
    assert "no comparisons to judge yet" in identical.support_words(_claims([]), "MountainCar")
    none = identical.support_words(_claims(["inconclusive", "equivalent"]), "the cart-pole")
    assert none.startswith("On the cart-pole no surprise-driven Teacher")
    assert none.endswith("this half of C1 is not reproduced.")
    part = identical.support_words(_claims(["reproduced", "inconclusive"]), "X")
    assert "1 of the 2 comparisons find" in part and part.endswith("reproduced in part.")
    every = identical.support_words(_claims(["reproduced"] * 3), "X")
    assert "every comparison finds" in every and every.endswith("C1 is reproduced.")


def test_mountaincar_baselines() -> None:
    seeds = _seeds({"ours": [(3, 100, 100)] * 2, "surprise": [(4, 100, 100)] * 2,
                    "trpo": [(2, 100, None), (134, 100, None), (None, 0, None)],
                    "ppo": [(18, 0, None)] * 2})  # fmt: skip
    text = identical.mountaincar_baselines(seeds)
    assert "at the end less often than the surprise-driven" in text
    assert "2 of its 3 Teachers hold the flag at the end" in text
    assert "found it first in epochs 2 to 134." in text and "PPO is the clearer failure" in text
    alike = _seeds({"ours": [(3, 0, 0)], "trpo": [(2, 100, None)], "ppo": [(5, 100, None)]})
    text = identical.mountaincar_baselines(alike)
    assert "as often as" in text and "no less often than TRPO" in text
    assert "1 of its 1 Teachers" in text and "in epoch 2." in text
    never = _seeds({"ours": [(3, 100, 100)], "trpo": [(None, 0, None)]})
    assert "lucky episodes" not in identical.mountaincar_baselines(never)


def test_cartpole_baselines() -> None:
    assert "No cart-pole runs" in identical.cartpole_baselines(
        _seeds({"ours": [(1, 1, 1)]}).iloc[:0]
    )
    early = _seeds({"ours": [(1, 300, 200)] * 2, "trpo": [(2, 100, None)] * 2,
                    "ppo": [(3, 50, None), (None, 0, None)]})  # fmt: skip
    text = identical.cartpole_baselines(early)
    assert text.startswith("Most TRPO and PPO Teachers earn reward late")
    assert "a median first epoch of at most 3" in text and "not sparse enough" in text
    late = _seeds({"ours": [(1, 300, 200)], "trpo": [(40, 0, None)], "ppo": [(None, 0, None)]})
    text = identical.cartpole_baselines(late)
    assert text.startswith("Fewer than half of the TRPO and PPO Teachers")
    assert "Not every method finds the reward early, the slowest by epoch 40." in text


def _takeoff(rows: dict[str, list[float]]) -> pd.DataFrame:
    frame = pd.DataFrame(rows).T
    frame.columns.name = "seed"
    return frame


def test_cheetah_pair_one_seed_stuck() -> None:
    seeds = _seeds({"ours": [(0, 300, 290), (0, 18.6, 23.4)],
                    "surprise": [(0, 350, 330), (0, 280, 237.9)]})  # fmt: skip
    takeoff = _takeoff({"ours": [100, INF], "surprise": [120, 600]})
    start = pd.Series([30.0, 37.9])
    text = identical.cheetah_pair(seeds, start, takeoff, 50.0)
    assert "the gap is one seed: the balancing Teacher of seed 1 never took off" in text
    assert "its late mean return is below what it earned untrained in epoch 0" in text
    assert "The other seed ends inside the surprise maximiser's range" in text
    assert "fail to get going where surprise maximisation does not" in text
    assert "42.1 for the surprise maximiser's seed 1, is inside the task's margin of 50" in text
    assert text.endswith("ours does not.")


def test_cheetah_pair_plural_none_and_ahead() -> None:
    seeds = _seeds({"ours": [(0, 5, 5), (0, 6, 6), (0, 400, 300)],
                    "surprise": [(0, 100, 100)] * 3})  # fmt: skip
    takeoff = _takeoff({"ours": [INF, INF, 50], "surprise": [INF, INF, 60]})
    text = identical.cheetah_pair(seeds, pd.Series([1.0, 1.0, 1.0]), takeoff, 50.0)
    assert "the gap is two seeds: the balancing Teachers of seeds 0 and 1 never took off" in text
    assert "below what" not in text
    assert "The other seed ends outside the surprise maximiser's range" in text
    assert "fail to get going" not in text
    assert "100.0 for the balancing Teacher's seed 2, is beyond the task's margin" in text
    assert text.endswith("ours does too.")
    fine = identical.cheetah_pair(seeds, pd.Series([1.0] * 3), _takeoff({"ours": [1, 2, 3],
                                  "surprise": [1, 2, 3]}), 200.0)  # fmt: skip
    assert fine.startswith("On HalfCheetah every balancing Teacher takes off")


def test_hard_start() -> None:
    shared = _takeoff({"ours": [90, INF], "surprise": [100, 624], "trpo": [110, 975],
                       "ppo": [40, 109]})  # fmt: skip
    text = identical.hard_start(shared)
    assert text.startswith("Seed 1 is the slow start of every TRPO-based Teacher")
    assert "not a failure of a kind of its own" in text
    assert text.endswith("PPO takes off first on every seed, and latest on seed 1 too.")
    own = _takeoff({"ours": [90, INF], "surprise": [700, 624], "ppo": [200, 10]})
    text = identical.hard_start(own)
    assert "is not the slowest of every other TRPO-based Teacher" in text
    assert text.endswith("PPO takes off earlier on some seeds than others.")


def test_weakest() -> None:
    index = pd.MultiIndex.from_product([["ours", "surprise"], [0, 1]], names=["method", "seed"])
    late = pd.Series([300.0, 63.9, 295.8, 172.1], index=index)
    text = identical.weakest(late, 1, "the head-angle task")
    assert text == (
        "On the head-angle task, seed 1 is the weakest Teacher of both methods too "
        "(63.9 and 172.1)."
    )
    late = pd.Series([300.0, -2.5, 100.0, 172.1], index=index)
    assert "is not the weakest Teacher of every method (−2.5 and 172.1)" in identical.weakest(
        late, 1, "X"
    )
    assert "no runs yet" in identical.weakest(pd.Series(dtype=float), 1, "X")


def test_student_term() -> None:
    terms = pd.DataFrame({"Student term": [0.0015, 0.0019], "Teacher bonus": [0.037, 0.0149]})
    index = pd.MultiIndex.from_tuples([("ours", 4), ("surprise", 4)])
    start = pd.Series([37.9, 37.9], index=index)
    text = identical.student_term(terms, 200, start, 4)
    assert "is small beside the Teacher's own surprise bonus: 4 % of it in the first 200" in text
    assert "13 % in the last" in text and "both earned 37.9 in epoch 0" in text
    assert "the two seed-4 runs are two different draws" in text
    big = pd.DataFrame({"Student term": [0.01], "Teacher bonus": [0.02]})
    text = identical.student_term(big, 100, pd.Series([1.0, 2.0], index=index), 4)
    assert "is not small beside" in text and "already differ in epoch 0" in text


def test_cheetah_baselines() -> None:
    fallen = pd.DataFrame(
        {"best": [341.8, 147.0]},
        index=pd.MultiIndex.from_tuples([("ppo", 3), ("ppo", 4)], names=["method", "seed"]),
    )
    passes = pd.DataFrame(
        {"passes": [656, 85, 503], "peak epoch": [952, 365, 999], "peak": [254.7, 307.7, 296.3]},
        index=["ours", "ppo", "trpo"],
    )
    text = identical.cheetah_baselines(passes, fallen, 200)
    assert text.startswith("PPO learns fastest by far (the table): its mean over seeds passes")
    assert "passes 200 in epoch 85, the next method's in epoch 503." in text
    assert "peaks in epoch 365 at 308, and then two of its Teachers fall back" in text
    close = passes.assign(passes=[100, 85, 120])
    text = identical.cheetah_baselines(close, fallen.iloc[:0], 200)
    assert "by far" not in text and text.endswith("the next method's in epoch 100.")
    never = passes.assign(passes=[INF, INF, INF])
    assert "no method's mean return over seeds passes 200" in identical.cheetah_baselines(
        never, fallen, 200
    )


def _vime(rows: dict[str, list[tuple]]) -> pd.DataFrame:
    """VIME-reward runs: per method, one ``(epochs with reward, first, late)`` per seed."""
    records = [
        {"method": m, "seed": s, "epochs": 1000, "epochs with reward": k,
         "first epoch with reward": f, "late mean return": late}
        for m, seeds in rows.items()
        for s, (k, f, late) in enumerate(seeds)
    ]  # fmt: skip
    table = pd.DataFrame(records).set_index(["method", "seed"])
    table["first epoch with reward"] = table["first epoch with reward"].astype("Int64")
    return table


VIME = {
    "ours": [(291, 106, 3.0), (170, 26, 9.2)],
    "surprise": [(181, 51, 2.0), (350, 29, 7.8)],
    "trpo": [(0, None, 0.0), (0, None, 0.0)],
    "ppo": [(59, 569, 0.1), (0, None, 0.0)],
}


def test_vime_table() -> None:
    table = identical.vime_table(_vime(VIME))
    assert table.loc["balancing Teacher", "first epoch with reward"] == "26 to 106"
    assert table.loc["PPO", "found the reward"] == 1 and table.loc["PPO", "Teachers"] == 2
    assert table.loc["PPO", "epochs with reward"] == "59"
    assert table.loc["TRPO", "epochs with reward"] == "none"
    assert table.loc["TRPO", "first epoch with reward"] == "–"


def test_vime_contrast() -> None:
    text = identical.vime_contrast(_vime(VIME))
    assert text.startswith("Every surprise-driven Teacher finds the reward by epoch 106")
    assert "Given time, PPO finds it too, on 1 of 2 seeds, late and seldom." in text
    assert text.endswith("Of the baselines only TRPO fails outright.")
    often = dict(VIME, ppo=[(400, 569, 0.1), (0, None, 0.0)])
    assert "on 1 of 2 seeds, late." in identical.vime_contrast(_vime(often))
    some = dict(VIME, ours=[(0, None, 0.0), (170, 26, 9.2)])
    assert identical.vime_contrast(_vime(some)).startswith("The surprise-driven Teachers find")
    worse = dict(VIME, ours=[(0, None, 0.0)] * 2, surprise=[(0, None, 0.0)] * 2)
    assert "does not make finding the reward more likely" in identical.vime_contrast(_vime(worse))
    assert identical.vime_contrast(_vime({"ours": VIME["ours"]})) == ""


def test_vime_learning() -> None:
    runs, code = _vime(VIME), pd.Series([19.0, 321.0, 398.0])
    text = identical.vime_learning(runs, code, 0)
    assert text == (
        "But finding is not learning: no Teacher's late mean return on VIME's reward exceeds "
        "9.2, against a median of 321 (at least 19) for the same sweep's Teachers on the "
        "code's reward, so none learned to run forward within its 1000 epochs."
    )
    assert "run not made yet comes" in identical.vime_learning(runs, code, 1)
    assert "The sweep's 3 runs not made yet come from" in identical.vime_learning(runs, code, 3)
    low = identical.vime_learning(runs, pd.Series([50.0]), 0)
    assert low.startswith("On how far they run: no Teacher") and "none learned" not in low
    alone = identical.vime_learning(runs, pd.Series(dtype=float), 0)
    assert alone == "No Teacher's late mean return on VIME's reward exceeds 9.2."


@pytest.mark.parametrize("name", ["ours", "surprise", "trpo", "ppo"])
def test_every_method_has_a_name(name: str) -> None:
    assert identical.NAMES[name] and identical.NAMES[name][0] != " "
