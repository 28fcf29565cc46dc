"""Chapter 9's readings of the heterogeneous pairs: functions of what the
chapter computes (claims rows of C2, per-seed late returns, the model study's
numbers) that return its Markdown, tables and phrases, so every verdict or count
it states follows the runs as seeds land. Minus signs are the book's ``−``."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import pandas as pd

from surprise_lib.core.stats import Comparison

MODEL_NAMES = {"default": "authors'", "book-model": "book's"}
NUMBER_WORDS = "none one two three four five six seven eight nine ten".split()
#: The verdicts in the order the readings give them; "undecided" is an
#: inconclusive comparison whose plan has stopped (:func:`worded`).
ORDER = ("reproduced", "equivalent", "contradicted", "inconclusive", "undecided")
STOPPED = "and its plan has stopped"
#: What a Student-gain verdict says, and a Teachers-alike verdict.
STUDENTS = {
    "reproduced": "the balancing Teacher's Students earn more, as the paper reports",
    "equivalent": "the Students are shown alike",
    "contradicted": "the surprise maximiser's Students earn more",
    "inconclusive": "the Students are not told apart yet",
    "undecided": f"the Students are not told apart, {STOPPED}",
}
TEACHERS = dict.fromkeys(ORDER, "the Teachers differ") | {
    "equivalent": "the Teachers are shown alike, as the paper reports",
    "inconclusive": "the Teachers are not told apart yet",
    "undecided": f"the Teachers are not told apart, {STOPPED}",
}


def worded(rows: pd.DataFrame) -> pd.Series:
    """Each claims row's verdict as the readings word it: "undecided" for an
    inconclusive comparison whose plan has stopped (its ``final`` column: the
    plan's last stage, or an earlier one that decided its primary test),
    whose words therefore say no "yet", as no more seeds are coming; the
    verdict itself otherwise."""
    final = rows["final"].fillna(False).astype(bool) if "final" in rows else False
    return rows.verdict.mask(final & (rows.verdict == "inconclusive"), "undecided")


def signed(x: float, digits: int = 0) -> str:
    """``x`` with its sign, the minus as the book prints it: ``+11``, ``−29``."""
    return f"{x:+.{digits}f}".replace("-", "−")


def count(k: int) -> str:
    """A count in words up to ten (``none`` for 0), in digits beyond."""
    return NUMBER_WORDS[k] if 0 <= k < len(NUMBER_WORDS) else str(k)


def listed(items: Iterable[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    items = list(items)
    return ", ".join(items[:-1]) + " and " + items[-1] if len(items) > 1 else "".join(items)


def seeds_phrase(n_a: int, n_b: int) -> str:
    """The seeds of a claims row's two arms (balancing, surprise maximiser)."""
    if n_a == n_b:
        return "one seed per arm" if n_a == 1 else f"{n_a} seeds per arm"
    return f"{n_a} seeds of the balancing Teacher and {n_b} of the surprise maximiser"


def _row(rows: pd.DataFrame, task: str, who: str) -> pd.Series | None:
    found = rows[(rows.task == task) & (rows.who == who)]
    return None if found.empty else found.iloc[0]


def flag_table(teacher: pd.Series, student: pd.Series) -> pd.DataFrame:
    """Per method, from late mean returns indexed by method and seed: who was
    at the flag late on (a late mean above zero), and who without the other."""
    teacher, student = teacher > 0, student > 0
    columns = {
        "seeds": teacher | True,
        "Teachers at the flag": teacher,
        "Students at the flag": student,
        "Students there without their Teacher": student & ~teacher,
        "Students stopped short of their Teacher": teacher & ~student,
    }
    counts = {k: v.groupby(level="method").sum() for k, v in columns.items()}
    return pd.DataFrame(counts).astype(int)


def _follow(flags: pd.DataFrame) -> str:
    alone = int(flags["Students there without their Teacher"].sum())
    stuck = int(flags["Students stopped short of their Teacher"].sum())
    if alone == stuck == 0:
        return (
            "the Students follow their Teachers: every Student that reached the flag had a "
            "Teacher that did, and the weaker engine stopped none whose Teacher did, so the "
            "flag lies within the Student's reach, as chapter 6 showed"
        )
    return (
        f"the Students mostly follow their Teachers, but {count(alone)} reached the flag "
        f"without them and the weaker engine stopped {count(stuck)} whose Teacher got there"
    )


def mountaincar_reading(rows: pd.DataFrame, flags: pd.DataFrame) -> str:
    """The weaker-engine pair: the Students' difference and its verdict (a
    claim of sameness), which Teachers still reach the flag (``flags``, a
    :func:`flag_table`) and whether the Students follow them."""
    row = _row(rows, "mountaincar-power", "student")
    if row is None or flags.empty:
        return "No MountainCar runs of both methods have been judged yet."
    verb = {
        "equivalent": "earn about as much as",
        "inconclusive": "cannot yet be told apart from",
        "undecided": "cannot be told apart from",
    }.get(worded(rows).loc[row.name], "earn less than" if row.difference < 0 else "earn more than")
    held = flags["Teachers at the flag"]
    ours, theirs = held.get("ours", 0), held.get("surprise", 0)
    many = "Fewer" if ours < theirs else "More" if ours > theirs else "As many"
    than = "as" if ours == theirs else "than"
    return (
        f"On MountainCar the balancing Teachers and their Students {verb} the "
        f"surprise-maximising pair, over {seeds_phrase(row.n_a, row.n_b)}: the Students' "
        f"returns differ by {signed(row.difference)} ({row.verdict} as a claim of "
        f"sameness). {many} balancing Teachers {than} surprise maximisers still reach the "
        f"flag late in training (the table below), and {_follow(flags)}."
    )


def _grouped(rows: pd.DataFrame, phrases: Mapping[str, str], names: Mapping[str, str]) -> str:
    parts, words = [], worded(rows)
    for verdict in ORDER:
        chosen = rows[words == verdict]
        if len(chosen):
            pairs = listed(f"the {names[t]}" for t in chosen.task)
            diffs = listed(signed(d) for d in chosen.difference)
            parts.append(f"with {pairs} {phrases[verdict]} ({diffs})")
    text = "; ".join(parts)
    return text[:1].upper() + text[1:] + "." if text else ""


def cartpole_reading(rows: pd.DataFrame, names: Mapping[str, str]) -> str:
    """The cart-pole pairs named in ``names`` (task → name): how widely the
    Students' seeds spread, and the Students' and the Teachers' verdicts,
    each pair's difference in brackets."""
    rows = rows[rows.task.isin(list(names))]
    students, teachers = rows[rows.who == "student"], rows[rows.who == "teacher"]
    if students.empty:
        return "No cart-pole pair has been judged yet."
    spread = (students[["sd_a", "sd_b"]].min(axis=1) >= students.mean_a.abs() / 2).all()
    wide = "widely (standard deviations of at least half the means, for returns of up to 500)"
    opening = f"On the cart-pole pairs the seeds spread {wide if spread else 'less widely'}."
    return " ".join(
        [opening, _grouped(students, STUDENTS, names), _grouped(teachers, TEACHERS, names)]
    ).strip()


def cheetah_reading(rows: pd.DataFrame, students: pd.DataFrame, notes: pd.Series) -> str:
    """The head-limited HalfCheetah pair: both verdicts, then the seeds both
    methods have run (``students``: late Student returns, columns ``ours`` and
    ``surprise``) and whether :func:`seed_table` marked any (``notes``)."""
    s = _row(rows, "halfcheetah-headangle", "student")
    t = _row(rows, "halfcheetah-headangle", "teacher")
    if students.empty or s is None or t is None:
        return "No head-angle seed has run for both methods yet."
    seeds = seeds_phrase(s.n_a, s.n_b) + (
        f" (the plan's stage {s.stage})" if s.get("stage") else ""
    )
    halves = (
        f"{seeds} leave both halves open (both rows of the table above are inconclusive)"
        if s.verdict == t.verdict == "inconclusive"
        else f"at {seeds} the table above reads the Students' difference as {s.verdict} "
        f"and the Teachers' as {t.verdict}"
    )
    if t.verdict == "contradicted":
        halves += (
            f": the balancing Teachers earn {'more' if t.difference > 0 else 'less'}, "
            "where the paper reports Teachers alike"
        )
    higher, n = int((students.ours > students.surprise).sum()), len(students)
    ended = f"ended higher in {higher} of the {n} seeds" if n > 1 else (
        f"{'ended' if higher else 'did not end'} higher in the one seed")  # fmt: skip
    marked = "; the table marks the seeds where both Students failed or a Teacher never got going"
    return (
        "On the HalfCheetah pair, whose Student may not pitch its torso past 1 rad, "
        f"{halves}.\n\nSeed by seed (the table below) the balancing Teacher's "
        f"Student {ended} both methods have run{marked if (notes != '').any() else ''}."
    )  # fmt: skip


def seed_table(
    students: pd.DataFrame, teachers: pd.DataFrame, *, failed: float = 50, stalled: float = 100
) -> pd.DataFrame:
    """Late Student returns seed by seed (columns ``ours``, ``surprise``), noting
    both Students below ``failed`` and a Teacher below ``stalled``."""
    who = {"ours": "the balancing Teacher", "surprise": "the surprise maximiser"}

    def note(seed: int) -> str:
        said = []
        if (students.loc[seed] < failed).all():
            said.append(f"both Students failed (below {failed:g})")
        slow = [who[m] for m in who if teachers.loc[seed, m] < stalled]
        if slow:
            said.append(f"{' and '.join(slow)} never got going (below {stalled:g})")
        return "; ".join(said)

    table = students[list(who)].round(1).rename(columns=lambda m: f"Student of {who[m][4:]}")
    return table.assign(note=[note(seed) for seed in students.index])


def _behind(held: Mapping[tuple[str, str], tuple[int, int]]) -> list[str]:
    """The models under which fewer balancing Teachers hold the flag."""
    return [v for v in ("default", "book-model") if held["ours", v][0] < held["surprise", v][0]]


def model_outcome(kl: Mapping[str, float], held: Mapping[tuple[str, str], tuple[int, int]]) -> str:
    """The model study's first reading: the median Student surprise (``kl`` per
    variant) under the book's model and the authors' (``default``), and under
    which fewer balancing Teachers hold the flag (``held``: (method, variant) →
    (Teachers at the flag, seeds))."""
    orders = abs(round(math.log10(kl["book-model"] / kl["default"])))
    by = f"by {count(orders)} order{'s' * (orders > 1)} of magnitude" if orders else "barely"
    behind = _behind(held)
    outcome = {
        2: "but not the outcome: under both models fewer balancing Teachers than surprise "
        "maximisers hold the flag (the table above). The sharp model was therefore not the "
        "reason for the gap, as we had suspected from three seeds.",
        1: "and with it the outcome: fewer balancing Teachers than surprise maximisers hold "
        f"the flag with the {MODEL_NAMES.get((behind or [''])[0])} model only (the table above).",
        0: "and with it the outcome: under neither model do fewer balancing Teachers than "
        "surprise maximisers hold the flag (the table above).",
    }[len(behind)]
    return (
        f"First, the choice of model changes the Student surprise {by}, its median from "
        f"{kl['book-model']:.2g} nats (book's) to {kl['default']:.2g} nats (authors'), {outcome}"
    )  # fmt: skip


def penalty_reading(penalty: str, gap: Comparison) -> str:
    """The second reading: a Student-surprise penalty of median ``penalty``
    (LaTeX) and whether the Teachers' late returns differ (``gap``, at 5 %)."""
    return (
        "Second, the two arms differ only in the Student-surprise term (with its weight "
        "at zero the balancing Teacher's run equals the surprise maximiser's draw for "
        f"draw; a test checks it), and a term as small as {penalty} nats per step (the "
        "median of $\\eta_S \\cdot$ KL) "
        + ("still changes what the Teacher does." if gap.p_value < 0.05 else
           "does not measurably change how the Teachers end.")
    )  # fmt: skip


def _epochs(found: pd.Series) -> str:
    epochs = sorted(int(e) for e in found)
    if len(epochs) == 1:
        return f"in epoch {epochs[0]}"
    if len(epochs) > 3:
        return f"between epochs {epochs[0]} and {epochs[-1]}"
    return f"in epochs {listed(str(e) for e in epochs)}"


def failures_reading(failed: pd.Series, who: str = "balancing Teacher",
                     model: str = "the authors' model") -> str:  # fmt: skip
    """What the Teachers (``who``) that missed the flag late on did: ``failed``
    holds each one's first rewarded epoch (NaN: it never found the flag)."""
    found = failed.dropna()
    n, never = len(failed), len(failed) - len(found)
    if n == 0:
        return f"Every {who} held the flag late on with {model}."
    if n == 1:
        did = "never found the flag" if never else f"found the flag {_epochs(found)} and lost it"
        return f"The one {who} that failed with {model} {did}."
    parts = [("all" if never == n else count(never)) + " never found the flag"] if never else []
    if len(found):
        parts.append(f"{'all' if never == 0 else count(len(found))} found it "
                     f"({_epochs(found)}) and lost it again")  # fmt: skip
    return f"Of the {count(n)} {who}s that failed with {model}, {' and '.join(parts)}."


def fit_reading(
    kl: Mapping[str, float], fitted: Comparison, default: Comparison, fisher: float, misses: str
) -> str:
    """The third reading: the authors' code's fitting schedule (``authors-fit``)
    against the library's (``default``): the Student surprise, the Teachers'
    gap (``fitted`` and ``default``), the balancing Teachers' share of the
    flag under the two (``fisher``, Fisher's exact p), then ``misses``."""
    factor = kl["default"] / kl["authors-fit"]
    change = (
        f"shrinks the Student surprise by a further factor of about {factor:.0f}"
        if factor >= 1
        else f"raises the Student surprise by a factor of about {1 / factor:.0f}"
    )
    same_sign = fitted.difference * default.difference > 0
    gap = ("narrows" if abs(fitted.difference) < abs(default.difference) else "widens") + (
        " the gap without closing it" if same_sign else " the gap and reverses it"
    )
    significant = fitted.p_value < 0.05
    inside = fitted.low <= default.difference <= fitted.high
    join = "but" if inside and not significant else "and"
    holds = "holds" if inside else "leaves out"
    chance = ("unlike", "within chance of", "well within chance of")[
        (fisher >= 0.05) + (fisher > 0.2)
    ]
    return (
        f"Third, the authors' code's fitting schedule {change} (a median of "
        f"{kl['authors-fit']:.2g} nats) and {gap}. {misses}\n\nWith that schedule the gap "
        f"between the Teachers (the table above) is {'' if significant else 'not '}significant "
        f"at {count(fitted.n_a)} seeds, {join} its interval {holds} the "
        f"{signed(default.difference)} of the default schedule, and the balancing Teachers' "
        f"share of the flag is {chance} their share there (Fisher's exact "
        f"test, $p = {fisher:.2f}$)."
    )


def model_verdict(gaps: Mapping[str, Comparison], over: Mapping[str, tuple[int, int]]) -> str:
    """The Teachers at the flag over every setting (``over``: method → (at the
    flag, seeds)), and whether the balancing Teachers' shortfall (a negative
    gap at 5 %) holds under the authors' model (``default``), the book's
    (``book-model``) and the authors' code's fitting schedule (``authors-fit``)."""
    (k, n), (k_s, n_s) = over["ours"], over["surprise"]
    held = (
        f"Over all {count(len(gaps))} settings the balancing Teacher held the flag on {k} of "
        f"{n} seeds and the surprise maximiser on {k_s} of {n_s}. "
    )
    behind = [v for v in gaps if gaps[v].p_value < 0.05 and gaps[v].difference < 0]
    opening = "The gap does not hold at both settings of the model,"
    if {"default", "book-model"} <= set(behind):
        opening = "The gap holds at both settings of the model, which the paper leaves unspecified,"
    fit = gaps["authors-fit"]
    if fit.difference >= 0:
        return f"{held}{opening} and the earlier fitting schedule points the other way."
    if "authors-fit" in behind:
        return f"{held}{opening} and it holds as well with the earlier fitting schedule."
    return (
        f"{held}{opening} and points the same way, though not significantly at {count(fit.n_a)} "
        "seeds, with the earlier fitting schedule."
    )


SAID = {
    "equivalent": "the Students are shown alike, so the gain the paper reports is not there",
    "reproduced": "the gain the paper reports is reproduced",
    "contradicted": "the surprise maximiser's Students earn more",
    "inconclusive": "the seeds do not decide it yet; the Reproduction report says how many would",
    "undecided": f"the seeds do not decide it, {STOPPED}",
}


def gains_summary(rows: pd.DataFrame, names: Mapping[str, str]) -> str:
    """The summary's bullet on the Students' gains: each pair's difference and
    verdict, then what each verdict means for the pairs that share it."""
    gains = rows[(rows.claim == "C2 Student gains") & rows.task.isin(list(names))]
    if gains.empty:
        return "- No pair's Students have been compared yet."
    readings = "; ".join(
        f"with the {names[r.task]} {signed(r.difference)} ({r.verdict})" for r in gains.itertuples()
    )
    words = worded(gains)
    verdicts = " ".join(
        f"With {listed('the ' + names[t] for t in gains.task[words == v])}, {SAID[v]}."
        for v in ORDER
        if (words == v).any()
    )
    return (
        "- The balancing Teacher's Students against the surprise maximiser's: "
        f"{readings}. {verdicts}"
    )


def model_summary(kl: Mapping[str, float], held: Mapping[tuple[str, str], tuple[int, int]],
                  fitted: Comparison) -> str:  # fmt: skip
    """The summary's bullet on the dynamics model (arguments as in
    :func:`model_outcome`, ``fitted`` the gap under the authors' code's fitting)."""
    ratio = kl["book-model"] / kl["default"]
    size = f"{ratio:,.2g}" if ratio < 100 else f"{float(f'{ratio:.2g}'):,.0f}"
    behind = len(_behind(held)) == 2
    way = "points the same way" if fitted.difference < 0 else "points the other way"
    return (
        f"- The dynamics model decides how large the Student surprise is (about {size} times "
        "larger with the book's sharper model than with the authors'), "
        + ("but not the MountainCar outcome. " if behind else "and with it the outcome. ")
        + "Because advantages are standardised, even a tiny penalty can steer a Teacher that "
        "has not yet found any reward. Fitted on an earlier revision of the authors' schedule "
        f"(30 steps of 64, a new optimiser per fit) the authors' model {way}."
    )


def students_takeaway(rows: pd.DataFrame, names: Mapping[str, str]) -> str:
    """The takeaway's sentence on the Students of the pairs in ``names``, by
    verdict; an open comparison that a registered plan follows says so."""
    gains = rows[(rows.claim == "C2 Student gains") & rows.task.isin(list(names))]
    plan = gains.get("registered", pd.Series(False, index=gains.index))
    words = worded(gains)
    open_plan = plan[words == "inconclusive"].any()
    said = {
        "equivalent": "the balancing Teacher's Students earn about as much as the surprise "
        "maximiser's, not more",
        "inconclusive": "the gain is still open"
        + (", and a registered plan is adding seeds" if open_plan else ""),
        "undecided": f"the gain stays open, {STOPPED}",
    }  # fmt: skip
    parts = [
        f"on {listed('the ' + names[t] for t in gains.task[words == v])} "
        + said.get(v, STUDENTS[v])
        for v in ORDER
        if (words == v).any()
    ]
    text = "; ".join(parts) or "no pair's Students have been compared yet"
    return text[:1].upper() + text[1:] + "."


TAKEAWAY = {
    "inconclusive": "the seeds do not yet say what the penalty does to the Teacher.",
    "undecided": "the plan has stopped, and its seeds do not say what the penalty does to "
    "the Teacher.",
    "equivalent": "both Teachers, and their Students, do alike.",
    "costs": "the penalty costs the Teacher the flag, and with it the Student.",
    "helps": "the penalty helps the Teacher to the flag, and the Student with it.",
}


def mountaincar_takeaway(rows: pd.DataFrame) -> str:
    """The takeaway's sentence on MountainCar, from its Teachers' row."""
    row = _row(rows, "mountaincar-power", "teacher")
    verdict = "inconclusive" if row is None else worded(rows).loc[row.name]
    if verdict == "contradicted":
        verdict = "costs" if row.difference < 0 else "helps"
    return "On MountainCar's weak engine " + TAKEAWAY[verdict]
