"""Chapter 8, identical Teacher and Student: small tables and short Markdown
readings of the tables the chapter computes, true however many seeds land."""

from __future__ import annotations

import numpy as np
import pandas as pd

from surprise_lib.analysis.report import support
from surprise_lib.core.stats import per_seed

#: A MountainCar episode earns 100 or nothing: a late mean above 50 holds the flag.
HELD = 50.0
FEW = 5  # a reward found within this many epochs is found "early"
NAMES = {"ours": "balancing Teacher", "surprise": "surprise maximiser", "trpo": "TRPO",
         "ppo": "PPO"}  # fmt: skip
WORDS = ["no", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten"]


def number(n: int) -> str:
    """``n`` as a word up to ten ("four"), else in digits."""
    return WORDS[int(n)] if 0 <= n < len(WORDS) else str(int(n))


def num(x: float, digits: int = 1) -> str:
    """``x`` to ``digits`` decimals with a true minus sign ("−3.5")."""
    return f"{x:.{digits}f}".replace("-", "−")


def seeds_words(seeds) -> str:
    """'seed 3' or 'seeds 11, 17 and 18'."""
    seeds = [str(s) for s in seeds]
    if len(seeds) == 1:
        return f"seed {seeds[0]}"
    return f"seeds {', '.join(seeds[:-1])} and {seeds[-1]}"


def span(values, unit: str = "") -> str:
    """'epochs 51 to 60', or 'epoch 517' when every value is the same."""
    low, high = values.min(), values.max()
    if low == high:
        return f"{unit} {low}".strip()
    return f"{unit + 's ' if unit else ''}{low} to {high}"


def late_and_first(runs: pd.DataFrame) -> pd.DataFrame:
    """Per method and seed of ``runs`` (one task): the ``first`` epoch with reward (or
    missing), the late mean returns of Teacher and Student, and the ``epochs`` run."""
    late = {
        who: per_seed(runs, f"{who}_return").droplevel(["experiment", "variant"])
        for who in ("teacher", "student")
    }
    first = runs[runs.teacher_return > 0].groupby(["method", "seed"]).epoch.min()
    return pd.DataFrame(
        {
            "first": first.reindex(late["teacher"].index).astype("Int64"),
            "teacher": late["teacher"],
            "student": late["student"],
            "epochs": runs.groupby(["method", "seed"]).epoch.max() + 1,
        }
    )


def _methods(seeds: pd.DataFrame) -> list[str]:
    return list(dict.fromkeys(seeds.index.get_level_values("method")))


def seed_counts(seeds: pd.DataFrame, level: float = 0.0, late: str = "earn reward late"):
    """Per method of :func:`late_and_first`: the seeds, those that ever earned
    a reward and their median first epoch with it, those whose late mean return
    exceeds ``level`` (column ``late``) and those that never earned any."""
    rows = {}
    for method in _methods(seeds):
        one = seeds.xs(method)
        rows[NAMES.get(method, method)] = {
            "seeds": len(one),
            "ever earned reward": int(one["first"].notna().sum()),
            "median first epoch": float(one["first"].astype(float).median()),
            late: int((one.teacher > level).sum()),
            "never earned any": int(one["first"].isna().sum()),
        }
    return pd.DataFrame.from_dict(rows, orient="index")


def flag_reading(seeds: pd.DataFrame, close: float = 10.0) -> str:
    """MountainCar, the pair against surprise maximisation: how many Teachers
    of each hold the flag, what became of the balancing Teachers that do not,
    and whether every Student follows its Teacher (late means within ``close``)."""
    if seeds.empty or "ours" not in _methods(seeds):
        return "No MountainCar runs of the balancing Teacher are in the results folder yet."
    counts = seed_counts(seeds, HELD, "held")
    said = [
        f"{counts.held[NAMES[m]]} of {counts.seeds[NAMES[m]]} {NAMES[m]}s"
        for m in ("ours", "surprise")
        if NAMES[m] in counts.index
    ]
    text = (
        f"On MountainCar {said[0]} hold the flag at the end (a late mean return above {HELD:.0f})"
    )
    text += f", against {said[1]}." if len(said) > 1 else "."
    ours = counts.loc[NAMES["ours"]]
    never = ours["never earned any"]
    lost = ours["seeds"] - ours["held"] - never
    if lost + never == 0:
        second = "Every balancing Teacher holds it."
    else:
        parts = [f"{number(lost)} found it and then seldom went back"] if lost else []
        parts += [f"{number(never)} never reached it"] if never else []
        second = f"Of the balancing Teachers that do not, {', and '.join(parts)} (the table)"
        if never:
            second += (
                ": with identical agents too, a balancing Teacher can miss the flag "
                "altogether, as chapter 9's did when its Student had the weaker engine"
            )
        second += "."
    gap = (seeds.teacher - seeds.student).abs().max()
    third = (
        "Every Student follows its Teacher: on every seed of both arms the two late means "
        f"lie within {num(gap)} of each other."
        if gap <= close
        else f"Not every Student follows its Teacher: on one seed the two are {num(gap)} apart."
    )
    return f"{text}\n\n{second}\n\n{third}"


def support_words(rows: pd.DataFrame, where: str) -> str:
    """Whether the claims ``rows`` of a claimed gain (surprise-driven Teacher
    against a plain learner) establish it, in one sentence about ``where``."""
    if rows.empty:
        return f"On {where} there are no comparisons to judge yet."
    n_for = int((rows.apply(support, axis=1) == "for").sum())
    said = "no surprise-driven Teacher earns significantly more than a plain learner"
    if n_for:
        which = "every comparison finds" if n_for == len(rows) else None
        which = which or f"{n_for} of the {len(rows)} comparisons find"
        said = f"{which} the surprise-driven Teacher ahead"
    verdict = ["not reproduced", "reproduced in part", "reproduced"][
        (n_for > 0) + (n_for == len(rows))
    ]
    return f"On {where} {said} (the comparison table): this half of C1 is {verdict}."


def _held(seeds: pd.DataFrame, methods: list[str]) -> float:
    rows = seeds[seeds.index.get_level_values("method").isin(methods)]
    return float((rows.teacher > HELD).mean()) if len(rows) else float("nan")


def mountaincar_baselines(seeds: pd.DataFrame) -> str:
    """MountainCar, the plain learners: how often they hold the flag against
    the surprise-driven Teachers, and what TRPO learns from lucky episodes."""
    plain, driven = _held(seeds, ["trpo", "ppo"]), _held(seeds, ["ours", "surprise"])
    how = "less often than" if plain < driven else "as often as"
    text = f"On MountainCar the plain learners hold the flag at the end {how} the "
    text += "surprise-driven Teachers (the counts above)."
    if "trpo" not in _methods(seeds) or seeds.xs("trpo")["first"].isna().all():
        return text
    trpo = seeds.xs("trpo")
    kept = trpo[trpo.teacher > HELD]
    text += (
        "\n\nAn untrained Gaussian policy's noise carries the car to the flag now and "
        "then (chapter 5), and TRPO learns from those lucky episodes: "
        f"{len(kept)} of its {len(trpo)} Teachers hold the flag at the end"
    )
    if kept.empty:
        return text + "."
    text += f", and they found it first in {span(kept['first'], 'epoch')}."
    if "ppo" in _methods(seeds):
        text += (
            " So PPO is the clearer failure of the two, and TRPO fails only in part."
            if _held(seeds, ["ppo"]) < _held(seeds, ["trpo"])
            else " PPO holds the flag no less often than TRPO."
        )
    return text


def cartpole_baselines(seeds: pd.DataFrame) -> str:
    """The cart-pole's plain learners: whether they still earn reward late and
    whether every method finds the reward within its first few epochs."""
    if seeds.empty:
        return "No cart-pole runs are in the results folder yet."
    table = seed_counts(seeds)
    plain = table.loc[[NAMES[m] for m in ("trpo", "ppo") if m in _methods(seeds)]]
    late = plain["earn reward late"].sum() / max(1, plain.seeds.sum())
    most = "Most" if late > 0.5 else "Fewer than half of the"
    text = f"{most} TRPO and PPO Teachers earn reward late in training (the counts above)."
    slowest = table["median first epoch"].max()
    if slowest <= FEW:
        return text + (
            " Every method, baselines included, first earns a reward within a few "
            f"epochs (the table below: a median first epoch of at most {slowest:g}), so "
            "on our swing-up the reward is not sparse enough for a drive to explore "
            "to matter."
        )
    return text + f" Not every method finds the reward early, the slowest by epoch {slowest:g}."


def cheetah_pair(seeds: pd.DataFrame, start: pd.Series, takeoff: pd.DataFrame,
                 margin: float) -> str:  # fmt: skip
    """HalfCheetah, the pair: which balancing Teachers never took off (``takeoff``: method
    by seed, inf for never; ``start``: their epoch-0 returns), how the rest compare with
    the surprise maximiser's, and how far each Student ends from its Teacher."""
    ours, rival = seeds.xs("ours"), seeds.xs("surprise")
    stuck = [s for s in ours.index if np.isinf(takeoff.loc["ours"].get(s, np.nan))]
    if not stuck:
        text = "On HalfCheetah every balancing Teacher takes off (the table below)."
    else:
        one = len(stuck) == 1
        text = (
            f"On HalfCheetah the gap is {'one seed' if one else number(len(stuck)) + ' seeds'}"
            f": the balancing {'Teacher' if one else 'Teachers'} of {seeds_words(stuck)} "
            "never took off"
        )
        if all(ours.teacher[s] < start[s] for s in stuck):
            text += f", and {'its' if one else 'their'} late mean return is below what "
            text += f"{'it' if one else 'they'} earned untrained in epoch 0"
        rest = ours.teacher.drop(stuck)
        inside = rest.between(rival.teacher.min(), rival.teacher.max()).all()
        other = "seed ends" if len(rest) == 1 else f"{number(len(rest))} seeds end"
        if len(rest):
            text += f". The other {other} {'inside' if inside else 'outside'} the surprise "
            text += "maximiser's range"
        if any(np.isfinite(takeoff.loc["surprise"].get(s, np.inf)) for s in stuck):
            text += (
                ". As on MountainCar, a balancing Teacher can fail to get going where "
                "surprise maximisation does not"
            )
        text += "."
    both = seeds.loc[["ours", "surprise"]]
    gaps = (both.teacher - both.student).abs()
    method, seed = gaps.idxmax()
    verdict = "inside" if gaps.max() <= margin else "beyond"
    text += (
        "\n\nWith identical bodies each Student ends near its Teacher: the largest gap "
        f"between the two late means, {num(gaps.max())} for the {NAMES[method]}'s seed "
        f"{seed}, is {verdict} the task's margin of {margin:g}."
    )
    ahead = "does too" if ours.teacher.mean() > rival.teacher.mean() else "does not"
    return text + (
        " The paper's commented-out reading of its figure (below) has the balancing "
        f"Teacher pull slightly ahead near the end; ours {ahead}."
    )


def hard_start(takeoff: pd.DataFrame) -> str:
    """Whether the balancing Teacher's latest start (``takeoff``: method by
    seed, inf for never) is also the latest of the other TRPO-based Teachers
    (a hard start they share) and of PPO."""
    seed = takeoff.loc["ours"].idxmax()
    others = [m for m in ("surprise", "trpo") if m in takeoff.index]
    shared = all(takeoff.loc[m].idxmax() == seed for m in others)
    if shared:
        text = (
            f"Seed {seed} is the slow start of every TRPO-based Teacher: the surprise "
            "maximiser and plain TRPO take off latest on it too (the table). So the "
            "balancing Teacher's slowest start is the extreme of a hard start that all "
            "three share, not a failure of a kind of its own."
        )
    else:
        text = (
            f"Seed {seed}, the balancing Teacher's slowest start, is not the slowest "
            "of every other TRPO-based Teacher, so its trouble there is its own."
        )
    if "ppo" in takeoff.index:
        ppo = takeoff.loc["ppo"]
        first = (ppo <= takeoff.drop("ppo").min()).all()
        text += (
            " PPO takes off "
            + ("first on every seed" if first else "earlier on some seeds than others")
            + (f", and latest on seed {seed} too." if ppo.idxmax() == seed else ".")
        )
    return text


def weakest(late: pd.Series, seed: int, where: str) -> str:
    """Whether ``seed`` is the weakest Teacher of every method of ``late`` (late
    mean returns indexed by method and seed) on the task ``where``."""
    if late.empty:
        return f"On {where} there are no runs yet."
    lowest = late.groupby(level="method").idxmin().map(lambda key: key[1])
    values = " and ".join(num(late[(m, seed)]) for m in lowest.index if (m, seed) in late)
    if (lowest == seed).all():
        return f"On {where}, seed {seed} is the weakest Teacher of both methods too ({values})."
    return f"On {where}, seed {seed} is not the weakest Teacher of every method ({values})."


def student_term(terms: pd.DataFrame, window: int, start: pd.Series, seed: int) -> str:
    """The Student term beside the Teacher's own surprise bonus (``terms``: one
    row per ``window`` epochs of the run of ``seed``), and whether the two
    TRPO-based Teachers of ``seed`` (``start``: epoch-0 returns) started alike."""
    share = terms["Student term"] / terms["Teacher bonus"]
    size = "small beside" if share.max() < 0.25 else "not small beside"
    text = (
        f"The Student term is {size} the Teacher's own surprise bonus: "
        f"{100 * share.iloc[0]:.0f} % of it in the first {window} epochs, "
        f"{100 * share.iloc[-1]:.0f} % in the last (the table).\n\n"
    )
    a, b = start[("ours", seed)], start[("surprise", seed)]
    if not np.isclose(a, b):
        return text + f"The two Teachers of seed {seed} already differ in epoch 0."
    return text + (
        "The two Teachers of a seed start from the same networks and random streams "
        f"(on seed {seed} both earned {num(a)} in epoch 0), yet their runs part from the "
        f"first update on: the two seed-{seed} runs are two different draws from a "
        "hard start."
    )


def cheetah_baselines(passes: pd.DataFrame, fallen: pd.DataFrame, level: float) -> str:
    """HalfCheetah, the fastest learner and how stably it learns. ``passes``:
    per method, the epoch its mean over seeds passes ``level`` (``passes``, inf
    for never), its ``peak epoch`` and ``peak``; ``fallen``: per method and
    seed, the Teachers that fell back from their best."""
    order = passes["passes"].sort_values()
    fast, e = order.index[0], order.iloc[0]
    if not np.isfinite(e):
        return f"On HalfCheetah no method's mean return over seeds passes {level:g}."
    text = f"{NAMES[fast]} learns fastest (the table): its mean over seeds passes {level:g}"
    text += f" in epoch {e:.0f}"
    if len(order) > 1 and np.isfinite(order.iloc[1]):
        far = " by far" if order.iloc[1] > 2 * e else ""
        text = text.replace("fastest", "fastest" + far)
        text += f", the next method's in epoch {order.iloc[1]:.0f}"
    mine = fallen[fallen.index.get_level_values("method") == fast]
    if mine.empty:
        return text + "."
    peak = passes.loc[fast]
    return text + (
        f".\n\nBut not stably: its mean peaks in epoch {peak['peak epoch']:.0f} at "
        f"{peak.peak:.0f}, and then {number(len(mine))} of its Teachers fall back to less "
        "than half their best (the table below)."
    )


def vime_table(runs: pd.DataFrame) -> pd.DataFrame:
    """Per method of the VIME-reward runs (per method and seed: ``epochs``,
    ``epochs with reward``, ``first epoch with reward``): how many Teachers
    found the reward, when first and how often."""
    rows = {}
    for method in _methods(runs):
        one = runs.xs(method, level="method")
        hit = one[one["epochs with reward"] > 0]
        rows[NAMES.get(method, method)] = {
            "Teachers": len(one),
            "found the reward": len(hit),
            "first epoch with reward": span(hit["first epoch with reward"]) if len(hit) else "–",
            "epochs with reward": span(hit["epochs with reward"]) if len(hit) else "none",
        }
    return pd.DataFrame.from_dict(rows, orient="index")


def vime_contrast(runs: pd.DataFrame) -> str:
    """On VIME's reward (``runs`` per method and seed, as for :func:`vime_table`):
    whether the surprise-driven Teachers find the reward sooner or more often."""
    methods = runs.index.get_level_values("method")
    driven, plain = methods.isin(["ours", "surprise"]), methods.isin(["trpo", "ppo"])
    found, first = runs["epochs with reward"] > 0, runs["first epoch with reward"]
    if not driven.any() or not plain.any():
        return ""
    latest = first[driven].max()
    if not (found[driven].all() and (first[plain & found] > latest).all()):
        if found[driven].mean() > found[plain].mean():
            return "The surprise-driven Teachers find the reward on more seeds than the rest."
        return "The surprise bonus does not make finding the reward more likely here."
    text = (
        f"Every surprise-driven Teacher finds the reward by epoch {latest}, and no plain "
        "learner does that early: the drive to explore does what the paper says it does, "
        "and what our runs on the authors' code's reward could not show."
    )
    late = list(dict.fromkeys(methods[plain & found]))
    least = runs[driven]["epochs with reward"].min()
    for m in late:
        mine = runs["epochs with reward"][methods == m]
        k = int((mine > 0).sum())
        text += f" Given time, {NAMES[m]} finds it too, on {k} of {len(mine)} seeds"
        text += ", late and seldom." if mine.max() < least else ", late."
    never = [NAMES[m] for m in ("trpo", "ppo") if m in methods and m not in late]
    if late and never:
        text += f" Of the baselines only {' and '.join(never)} fails outright."
    return text


def vime_learning(runs: pd.DataFrame, code_reward: pd.Series, left: int) -> str:
    """On VIME's reward: how far the Teachers ran, against the same sweep's on the
    code's reward (late means ``code_reward``), and the ``left`` runs still to make."""
    best, epochs = runs["late mean return"].max(), runs.epochs.min()
    text = f"No Teacher's late mean return on VIME's reward exceeds {num(best)}"
    if len(code_reward):
        ran = best < 0.1 * code_reward.median()
        text = ("But finding is not learning: n" if ran else "On how far they run: n") + text[1:]
        text += (
            f", against a median of {code_reward.median():.0f} (at least "
            f"{code_reward.min():.0f}) for the same sweep's Teachers on the code's reward"
        )
        if ran:
            text += f", so none learned to run forward within its {epochs} epochs"
    if left > 0:
        runs = "run not made yet comes" if left == 1 else f"{left} runs not made yet come"
        text += f".\n\nThe sweep's {runs} from `surprise-lib sweep halfcheetah-reward "
        text += "--out results`, which skips the ones done"
    return text + "."
