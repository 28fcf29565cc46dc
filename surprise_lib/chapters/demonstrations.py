"""Chapter 10, What the Teacher shows: its sentences, read off its tables as Markdown (or text
for glue) that stays true as seeds land, on any machine. Arms: ``"ours"``, ``"surprise"``."""

from __future__ import annotations

import numpy as np
import pandas as pd

from surprise_lib.core.stats import Comparison, wilson_interval

LABEL = {"ours": "balancing Teacher", "surprise": "surprise-maximising Teacher"}
WORDS = "none one two three four five six seven eight nine ten".split()
TIMES = {1: "once", 2: "twice"} | {n: f"{(WORDS + [n])[min(n, 11)]} times" for n in range(3, 100)}
ORDINAL = "first second third fourth fifth sixth seventh eighth ninth tenth".split()
#: What a plan's verdict says about C3.
READING = {
    "contradicted": "the balancing Teacher demonstrates smaller forces, not larger ones",
    "reproduced": "the balancing Teacher demonstrates larger forces, as C3 says",
    "equivalent": "the two Teachers demonstrate forces equal within the margin",
    "inconclusive": "the seeds do not decide it",
}
#: The takeaway's words for each verdict of C3's plan.
TAKEAWAY = {
    "contradicted": "contradicted here: over all seeds the balancing Teacher's are smaller",
    "reproduced": "reproduced here: over all seeds the balancing Teacher's are larger",
    "equivalent": "not reproduced: over all seeds the two are equal within the margin",
    "inconclusive": "not decided by these seeds",
}
#: How a Teacher that lost the flag behaves, in the order :func:`failure_kinds` tests.
KINDS = {
    "one way": "push mostly one way",
    "still": "sit still near the bottom of the valley",
    "noisy": "stay almost as noisy as the untrained policy",
    "wide": "swing widely without staying at the flag",
}


def _paras(*texts: str) -> str:
    """Paragraphs of Markdown, each written over several lines (one: a line)."""
    return "\n\n".join(" ".join(t.split()) for t in texts if t)


def count(n: int) -> str:
    """A count in words up to ten, in digits above."""
    return WORDS[n] if 0 <= n <= 10 else str(n)


def signed(x: float, digits: int = 3) -> str:
    """A number with its sign, minus as the book prints it (−)."""
    return f"{x:+.{digits}f}".replace("-", "−")


def p_is(p: float) -> str:
    """Welch's p as the prose gives it."""
    if not np.isfinite(p):
        return "too few seeds for a p-value"
    return "p < 0.001" if p < 0.001 else f"p = {p:.3f}"


def _seeds(seeds: list[int]) -> str:
    """ "seed 5", "seeds 0 and 6", "seeds 1, 4 and 8"; a count above four."""
    if len(seeds) > 4:
        return f"{count(len(seeds))} seeds"
    listed = ", ".join(map(str, seeds[:-1])) + " and " * (len(seeds) > 1) + str(seeds[-1])
    return ("seeds " if len(seeds) > 1 else "seed ") + listed


def _share(share: float) -> str:
    if share in (0, 1):
        return "every replayed episode" if share else "none of the replayed episodes"
    return f"{round(100 * share)} % of the replayed episodes"


def one_seed_reading(episodes: pd.DataFrame) -> str:
    """What one seed's Teachers do at each snapshot after the first, from its replayed
    episodes (``method``, ``epoch``, ``steps``, ``reached``, ``mean_abs_force``)."""
    parts = []
    for epoch, rows in episodes[episodes.epoch > 0].groupby("epoch"):
        by = rows.groupby("method")[["reached", "steps", "mean_abs_force"]].mean()
        if not {"ours", "surprise"} <= set(by.index):
            continue
        o, s = by.loc["ours"], by.loc["surprise"]
        if o.reached == s.reached == 1:
            quicker = "balancing" if o.steps < s.steps else "surprise-maximising"
            reach = f"both reach the flag in every replayed episode, the {quicker} one sooner"
        else:
            reach = _paras(f"""the balancing Teacher reaches the flag in {_share(o.reached)}
                and the surprise-maximising one in {_share(s.reached)}""")
        f_o, f_s = o.mean_abs_force, s.mean_abs_force
        name, hi, lo = ("ours", f_o, f_s) if f_o > f_s else ("surprise", f_s, f_o)
        unlike = ", the opposite of the paper's figure" * (name == "surprise")
        force = f"The {LABEL[name]} uses the larger forces ({hi:.2f} against {lo:.2f}){unlike}."
        if abs(f_o - f_s) < 0.02:
            force = f"The two use about the same forces ({f_o:.2f} and {f_s:.2f})."
        parts.append(f"By epoch {epoch}, {reach}. {force}")
    return "\n\n".join(parts)


def _lower_at(summary: pd.DataFrame, epochs: list[int], column: str, words: tuple) -> str:
    """Where the balancing arm's ``column`` is below the other's: words[0], else words[1]."""
    low = [summary.loc[("ours", e), column] < summary.loc[("surprise", e), column] for e in epochs]
    if all(low) or not any(low):
        return f"{words[0] if low[0] else words[1]} at epochs " + " and ".join(map(str, epochs))
    pairs = zip(epochs, low, strict=True)
    return ", ".join(f"{words[0] if x else words[1]} at epoch {e}" for e, x in pairs)


def replays_reading(summary: pd.DataFrame) -> str:
    """One model's replays over seeds: ``summary`` is indexed by method and
    epoch, with the share of episodes at the flag (``reached``) and the mean
    and std over seeds of the mean $|f|$ (``force_mean``, ``force_std``)."""
    epochs = sorted(e for e in summary.index.get_level_values("epoch").unique() if e > 0)
    last = summary.xs(epochs[-1], level="epoch")
    away = last.force_mean["ours"] < last.force_mean["surprise"]
    return _paras(
        f"""The final surprise-maximising snapshots reach the flag in
        {_share(last.reached["surprise"])} and the balancing ones in
        {_share(last.reached["ours"])}.""",
        f"""The balancing Teacher's mean $|f|$ is
        {_lower_at(summary, epochs, "force_mean", ("lower", "higher"))} than the surprise
        maximiser's, with a spread across seeds
        {_lower_at(summary, epochs, "force_std", ("narrower", "wider"))}.
        {"The replays already point away from C3." if away else "At the end they go C3's way."}""",
    )


def curve_reading(ours: pd.DataFrame, surprise: pd.DataFrame, base: float, at: int = 50) -> str:
    """Both Teachers' mean force over training, as mean and std over seeds by epoch
    (:func:`surprise_lib.chapters.bands.mean_std`), read at epoch ``at`` and at the end, where the
    balancing Teacher is compared with the untrained policy's force ``base``."""
    o, s = ours.loc[at, "mean"], surprise.loc[at, "mean"]
    early = f"At epoch {at} the two Teachers push about equally hard"
    if abs(o - s) >= 0.03:
        early = f"At epoch {at} the {LABEL['ours' if o > s else 'surprise']} already pushes harder"
    end_o, end_s = ours.iloc[-1], surprise.iloc[-1]
    near = ", about the untrained level," if abs(end_o["mean"] - base) < 0.05 else ","
    r = end_o["std"] / end_s["std"] if end_s["std"] > 0 else 1.0
    spread = "a narrower spread" if r <= 1 / 1.5 else "a similar spread"
    if r >= 1.5:
        spread = f"a spread about {TIMES[min(round(r), 99)]} as wide"
    return _paras(f"""{early} ({o:.2f} and {s:.2f}). In the last epoch the
        surprise-maximising Teacher is at {end_s["mean"]:.2f} and the balancing one at
        {end_o["mean"]:.2f}{near} with {spread}.""")


def plan_reading(row: pd.Series, stages: pd.DataFrame) -> str:
    """C3's row of the claims table at the plan's last look, with the plan's
    looks (``stages``, indexed by stage, with a ``decision`` column)."""
    crossed = stages[stages.decision != "continue"].index
    when = f", decided at stage {crossed[0]}." if len(crossed) else "; no look has ended the plan."
    return _paras(
        f"""At its last look the plan holds {row.n_a} seeds per arm and finds a difference of
        {signed(row.difference)} (balancing minus surprise-maximising), {p_is(row.p_welch)}
        against the look's level of {row.level:.3f}.""",
        f"The plan's verdict is **{row.verdict}**: {READING[row.verdict]}{when}",
    )


def post_hoc_reading(post) -> str:
    """The post hoc reading of C3 (:func:`surprise_lib.analysis.sensitivity.among_found`)."""
    alike = not post.p_welch < 0.05
    last = """The forces differ among the successful Teachers too, so the verdict does not
        come only from the Teachers that fail."""
    if alike:
        last = """The successful Teachers' forces do not differ detectably, and the balancing
            Teacher does not fail more often."""
    if alike and post.never_a > post.never_b:
        last = """So the registered test's verdict comes from the Teachers that fail: the
            balancing Teacher fails more often, and when it succeeds it pushes about as hard
            as the surprise maximiser."""
    return _paras(
        f"""In their last {post.earned_within} epochs, {post.never_a} of the {post.n_a}
        balancing Teachers {"earns" if post.never_a == 1 else "earn"} no reward, against
        {post.never_b} of the {post.n_b} surprise maximisers.""",
        f"""Among the Teachers that do earn reward, the balancing ones push {post.mean_a:.3f}
        on average and the surprise maximisers {post.mean_b:.3f}, a difference of
        {signed(post.difference)} ({p_is(post.p_welch)});
        on all seeds Mann–Whitney's p is {post.p_mann_whitney:.2f}. {last}""",
    )


def _at_flag(c: Comparison | None) -> str:
    if c is None:
        return "Among the Teachers at the flag an arm has too few seeds to compare."
    noise = "far inside the noise" if c.p_value > 0.2 else "within the noise"
    how = "harder" if c.difference > 0 else "less hard"
    how = f"a little {how}, {noise}" if not c.p_value < 0.05 else f"clearly {how}"
    ceiling = " Both means sit close to the bang-bang ceiling." * (min(c.mean_a, c.mean_b) > 0.8)
    return _paras(f"""Among the {count(c.n_a)} balancing and {count(c.n_b)}
        surprise-maximising Teachers at the flag, the balancing ones push {how}: a difference
        of {signed(c.difference)}, {p_is(c.p_value)}.{ceiling}""")


def split_reading(
    every: Comparison, at_flag: Comparison | None, lost: tuple, model: str, plan: float = np.nan
) -> str:
    """The C3 comparison over one model's seeds (``every``), then among the
    seeds whose Teacher reached the flag. ``lost`` counts the Teachers not at
    the flag (balancing, surprise-maximising); ``plan`` is the difference at
    the plan's last look, when the two are to be set side by side."""
    verdict = every.verdict(expect_positive=True)
    just = ", but only just" if verdict != "inconclusive" and every.p_value > 0.04 else ""
    same = "the same" if np.sign(plan) == np.sign(every.difference) else "the opposite"
    first = _paras(f"""With {model}, the test over Fig. 3's seeds at a fixed 5 % points
        {"against" if every.difference < 0 else "with"} C3: a difference of
        {signed(every.difference)}, {p_is(every.p_value)}, **{verdict}**{just}.""") + (
        f" The plan's last look has {same} sign." if np.isfinite(plan) else ""
    )
    a, b = lost
    second = _paras(f"""Behind it are the Teachers that lose the flag: {count(a)} of the
        {count(every.n_a)} balancing Teachers are not at the flag late in training, against
        {count(b)} of the {count(every.n_b)} surprise-maximising ones.""")
    if a <= b:
        second = _paras(f"""Losing the flag does not set the arms apart: {count(a)} balancing
            and {count(b)} surprise-maximising Teachers are not at the flag late in training.""")
    return f"{first}\n\n{second}\n\n{_at_flag(at_flag)}"


def success_reading(hits: pd.DataFrame) -> str:
    """Which Teachers, and which Students, still reach the flag late in
    training: one row per seed and arm, with ``method``, ``teacher`` and
    ``student`` (booleans)."""
    k = hits.groupby("method").teacher.sum().astype(int)
    n = hits.groupby("method").size()
    differ = int((hits.teacher != hits.student).sum())
    (lo_o, hi_o), (lo_s, hi_s) = (wilson_interval(k[m], n[m]) for m in ("ours", "surprise"))
    students = ", and each Student succeeds exactly when its Teacher does."
    if differ:
        students = _paras(f"""; {count(differ)} of the Students {"does" if differ == 1 else "do"}
            not succeed exactly when their Teacher does.""")
    intervals = " The Teachers' two Wilson intervals overlap."
    if hi_o < lo_s or hi_s < lo_o:
        intervals = " " + _paras("""The Teachers' two Wilson intervals do not overlap: a
            difference between the methods that the paper does not report.""")
    head = f"""{count(k["ours"]).capitalize()} of {count(n["ours"])} balancing Teachers
        still reach the flag late in training, against {count(k["surprise"])} of
        {count(n["surprise"])} surprise maximisers"""
    return _paras(head) + students + intervals


def strip_reading(force: pd.Series, reached: pd.Series, method: pd.Series) -> str:
    """The per-seed strip of C3's statistic: ``force``, ``reached`` and
    ``method`` are aligned, one entry per seed and arm."""
    filled, hollow = force[reached], force[~reached]
    if hollow.empty or filled.empty:
        return "Every Teacher " + ("still reached the flag." if hollow.empty else "lost the flag.")
    text = f"The hollow points spread from {hollow.min():.2f} to {hollow.max():.2f}; "
    text += f"the filled ones of both arms lie between {filled.min():.2f} and {filled.max():.2f}."
    ours, kept = force[method == "ours"], force[(method == "ours") & reached]
    if len(kept) == len(ours) or len(kept) < 2:
        return text
    narrower = " and narrow its spread" if kept.std() < ours.std() else ""
    return _paras(
        text,
        f"""Leaving the hollow points out would move the balancing arm's mean from
        {ours.mean():.2f} to {kept.mean():.2f}{narrower}; the surprise-maximising arm's mean
        is {force[method == "surprise"].mean():.2f}.""",
    )


def failure_kinds(rows: pd.DataFrame) -> pd.Series:
    """How each Teacher that lost the flag behaves in its final replays, a key
    of :data:`KINDS` per seed, from its ``mean_force``, ``mean_abs_force``,
    ``lowest_position``, ``highest_position`` and noise ``sigma_T``."""

    def kind(r: pd.Series) -> str:
        if r.mean_abs_force >= 0.4 and abs(r.mean_force) >= 0.8 * r.mean_abs_force:
            return "one way"
        if r.sigma_T >= 0.6 and r.highest_position - r.lowest_position < 1.0:
            return "noisy"
        return "still" if r.highest_position - r.lowest_position < 0.3 else "wide"

    return rows.apply(kind, axis=1) if len(rows) else pd.Series(dtype=str)


def failure_reading(rows: pd.DataFrame) -> str:
    """The Teachers that lost the flag, by kind (:func:`failure_kinds`), with
    ``first epoch at flag`` (NaN: never) and the ``C3 statistic`` per seed."""
    if rows.empty:
        return "Every balancing Teacher still reached the flag: none lost it."
    kinds = failure_kinds(rows)
    found = [k for k in KINDS if (kinds == k).any()]
    text = "They do not fail in one way:" if len(found) > 1 else "They fail in one way:"
    for k in found:
        seeds = sorted(int(s) for s in kinds.index[kinds == k])
        verb, rest = KINDS[k].split(" ", 1)
        verb += ("es" if verb.endswith("sh") else "s") * (len(seeds) == 1)
        text += f"\n- {_seeds(seeds)} {verb} {rest};"
    c3, earlier = rows["C3 statistic"], int(rows["first epoch at flag"].notna().sum())
    tail = f"""{count(earlier).capitalize()} of {count(len(rows))} had reached the flag
        earlier in training and stopped going there. Their C3 statistic runs from
        {c3.min():.2f} to {c3.max():.2f}."""
    return text.rstrip(";") + ".\n\n" + _paras(tail)


def two_cars_reading(teacher: dict, student: dict) -> tuple[str, str]:
    """One final policy driving the Teacher's car and the Student's: per car
    its ``steps``, whether it ``reached`` the flag, its ``mean_abs_force``, the
    climbs that fell short as ``stalls`` (position, step) and whether it hit
    the left ``wall``. The Markdown, and a phrase for the summary."""
    n_t, n_s = len(teacher["stalls"]) + 1, len(student["stalls"]) + 1
    text = f"In the Teacher's car the policy swings {TIMES[n_t]} and " + (
        f"reaches the flag after {teacher['steps']} steps."
        if teacher["reached"]
        else f"does not reach the flag in {teacher['steps']} steps."
    )
    text += " In the Student's car the policy drives the same way, and "
    if n_s > n_t:
        (x, t), back = student["stalls"][0], " into the left wall" * student["wall"]
        text = text.replace("the policy drives the same way, and", "the same opening falls short:")
        text += f"the first climb stops at position {x:.2f} at step {t}, ".replace("-", "−")
        text += f"the car rolls back{back}, and "
    text += (
        f"the {ORDINAL[min(n_s, 10) - 1]} climb reaches the flag after {student['steps']} steps."
        if student["reached"]
        else f"the car does not reach the flag in {student['steps']} steps."
    )
    f_t, f_s = teacher["mean_abs_force"], student["mean_abs_force"]
    phrase = f"by swinging {TIMES[n_s]} instead of {TIMES[n_t]}"
    phrase = phrase if n_s != n_t else "with as many swings"
    same = abs(f_t - f_s) < 0.1
    copes = f"""The policy is not a fixed sequence of forces but a response to the state: it
        copes with the weaker car {phrase}, not by pushing harder."""
    return _paras(
        text,
        f"""The mean force is {"almost" if same else "not"} the same in both cars ({f_t:.2f}
        and {f_s:.2f}). {copes if same and student["reached"] and n_s > n_t else ""}""",
    ), phrase


def both_cars_reading(rows: pd.DataFrame) -> str:
    """The final Teachers at the flag replayed in both cars: a row per model
    (``variant``), ``method`` and ``car``, with ``episodes at the flag``,
    ``mean steps`` and ``mean |f|``."""
    if rows.empty:
        return "No final Teacher reached the flag, so there is nothing to replay."
    cars = rows.set_index(["variant", "method", "car"]).unstack("car")
    share = cars["episodes at the flag"]["Student"]
    text = _paras(f"""Every final snapshot that reaches the flag in the Teacher's car reaches
        it in the Student's car as well, in every replayed episode, with either method and
        {"either model" if rows.variant.nunique() > 1 else "this model"}.""")
    if not (share == 1).all():
        text = _paras(f"""Not every final snapshot that reaches the flag in the Teacher's car
            reaches it in the Student's: there the arms reach it in {round(100 * share.min())} %
            to {round(100 * share.max())} % of the replayed episodes.""")
    ratio = cars["mean steps"]["Student"] / cars["mean steps"]["Teacher"]
    force = (cars["mean |f|"]["Student"] - cars["mean |f|"]["Teacher"]).abs().max()
    text += " " + _paras(f"""It takes {ratio.min():.1f} to {ratio.max():.1f} times as many
        steps there, and the mean $|f|$ changes by at most {force:.2f}.""")
    if (share == 1).all():
        text += "\n\n" + _paras("""A policy that reacts to the state is, on this task,
            already a good teacher for the weaker car. That may be why the paper finds no gain
            for the Student from the balancing Teacher here: a Student that clones such a
            Teacher well enough reaches the flag too.""")
    return text


def takeaway(row: pd.Series, post) -> str:
    """The takeaway on C3 (plain text, for glue), from its plan's row and the
    post hoc reading (:func:`surprise_lib.analysis.sensitivity.among_found`)."""
    text = "The paper's claim of larger forces for the weaker car is " + TAKEAWAY[row.verdict]
    if row.verdict != "reproduced" and post.never_a > post.never_b and not post.p_welch < 0.05:
        text += ", and more of its Teachers never reach the flag. Among Teachers that do, "
        return text + "the forces are alike, a reading made after the fact."
    return text + "."


def summary_lines(plan: pd.Series, tests: dict, at_flag: dict, lost: dict, kinds: list) -> str:
    """The summary on C3 as Markdown bullets: ``tests`` (all seeds), ``at_flag`` (or None)
    and ``lost`` (balancing, surprise-maximising) by model, and :data:`KINDS` keys."""
    said = "; ".join(
        f"with {m} they are {'smaller' if c.difference < 0 else 'larger'} "
        f"({p_is(c.p_value)}, **{c.verdict(expect_positive=True)}**)"
        for m, c in tests.items()
    )
    alike = all(c is not None and not c.p_value < 0.05 for c in at_flag.values())
    words = {"contradicted": "contradicts it", "reproduced": "reproduces it"}
    ps = " and ".join(p_is(c.p_value) if c else "too few seeds" for c in at_flag.values())
    counts = "; ".join(f"{count(a)} and {count(b)} with {m}" for m, (a, b) in lost.items())
    more = all(a > b for a, b in lost.values())
    named = [KINDS[k] for k in kinds]
    named = ", ".join(named[:-1]) + " or " + named[-1] if len(named) > 1 else "".join(named)
    those = f" Those Teachers {named}." if kinds else ""
    return "\n".join(
        [
            f"- Over Fig. 3's seeds, the balancing Teacher's forces against the others': {said}.",
            _paras(f"""- The pre-registered plan, at {plan.n_a} seeds per arm with the authors'
                model, {words.get(plan.verdict, "does not reproduce it")}: a difference of
                {signed(plan.difference)}, {p_is(plan.p_welch)} against its last look's level
                of {plan.level:.3f}, **{plan.verdict}**.""")
            + ("" if plan.verdict == "reproduced" else " **C3 is not reproduced.**"),
            _paras(f"""- Split by success, the Teachers that still reach the flag push
                {"about equally hard" if alike else "differently"} with both methods
                ({ps})."""),
            "- Teachers that lose or never find the flag, balancing and surprise-maximising: "
            + counts
            + (", so the gap comes from the balancing ones." if more else ".")
            + those,
        ]
    )
