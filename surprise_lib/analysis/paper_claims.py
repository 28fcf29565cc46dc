"""The paper's claims as data: each comparison the book tests, with its arms,
statistic, claimed direction and equivalence margin, and where the book
discusses it. :func:`surprise_lib.analysis.verdicts.claims` judges them all.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["CLAIMS", "MARGINS", "SECTIONS", "Claim", "Margin"]


@dataclass(frozen=True)
class Margin:
    """An equivalence margin: the largest difference that counts as "the same"."""

    value: float
    reason: str


#: Equivalence margins, fixed before the sequential sweeps: 10 % of the range
#: the statistic can take on the task.
MARGINS = {
    "mountaincar": Margin(10.0, "10 % of MountainCar's return range, 0 to 100 (100 for the flag)"),
    "cartpole": Margin(50.0, "10 % of the cart-pole's return range, 0 to 500 (1 per upright step)"),
    "halfcheetah": Margin(
        50.0,
        "10 % of HalfCheetah's return range, 0 to 500 (1 per step beyond 5 m, 500 steps); "
        "the top is out of reach, since the torso needs steps to get 5 m out, but it is the "
        "range the reward allows, stated before any run, as for the cart-pole",
    ),
    "force": Margin(0.1, "10 % of the mean |force| range, 0 to 1 (actions clipped to [-1, 1])"),
    "success": Margin(0.1, "10 % of a share's range, 0 to 1"),
}


@dataclass(frozen=True)
class Claim:
    """One comparison the book tests: arm a against arm b on one statistic.

    Arms are ``"method"`` or ``"method/variant"`` (variant ``default`` when
    left out), as in the results folder. ``direction`` is the sign the paper
    gives to mean(a) - mean(b): +1 or -1 for a claimed difference, 0 for a
    claimed sameness, which is judged by TOST with ``margin``.
    """

    claim: str
    task: str
    who: str
    arm_a: str
    arm_b: str
    statistic: str
    direction: int
    margin: Margin
    chapter: str
    figure: str
    paper: str

    @property
    def section(self) -> str:
        """The heading anchor of the chapter section that tests the claim."""
        return SECTIONS[self.claim]

    def arm(self, which: str) -> tuple[str, str]:
        method, _, variant = getattr(self, f"arm_{which}").partition("/")
        return method, variant or "default"


#: Where each claim is tested: the anchor of its section in its chapter.
SECTIONS = {
    "C1 pair = surprise": "the-teacher-student-pair-against-surprise-maximisation",
    "C1 baselines fail": "learners-without-a-drive-to-explore",
    "C1 baselines fail (authors' baseline settings)": "learners-without-a-drive-to-explore",
    "C2 Students alike": "testing-c2",
    "C2 Student gains": "testing-c2",
    "C2 Teachers alike": "testing-c2",
    "C3 larger forces": "testing-c3",
    "C4 heavier weight": "figure-4-a-heavier-student-weight-on-halfcheetah",
}


def _c1() -> list[Claim]:
    rows = []
    tasks = {"mountaincar": "mountaincar", "cartpole": "cartpole", "halfcheetah": "halfcheetah"}
    for task, margin in tasks.items():
        rows.append(Claim(
            "C1 pair = surprise", task, "teacher", "ours", "surprise", "teacher_return", 0,
            MARGINS[margin], "08_identical_agents", "Fig. 1",
            "with identical agents the balancing Teacher learns as well as surprise maximisation",
        ))  # fmt: skip
        rows.append(Claim(
            "C1 pair = surprise", task, "student", "ours", "surprise", "student_return", 0,
            MARGINS[margin], "08_identical_agents", "Fig. 1",
            "and so does its Student, against the surprise maximiser's Student",
        ))  # fmt: skip
    for task, margin in tasks.items():
        for a in ("ours", "surprise"):
            for b in ("trpo", "ppo"):
                rows.append(Claim(
                    "C1 baselines fail", task, "teacher", a, b, "teacher_return", 1,
                    MARGINS[margin], "08_identical_agents", "Fig. 1",
                    "TRPO and PPO without a surprise bonus earn low returns",
                ))  # fmt: skip
    # VIME's sparser reward pays only for forward progress and most epochs earn
    # nothing, so the statistic is whether the Teacher found the reward at all
    # (1 or 0 per seed; surprise_lib.analysis.verdicts.FOUND_REWARD).
    for ours in ("surprise", "ours"):
        for baseline in ("trpo", "ppo"):
            rows.append(Claim(
                "C1 baselines fail", "halfcheetah", "teacher", f"{ours}/vime-reward",
                f"{baseline}/vime-reward", "teacher_found_reward", 1, MARGINS["success"],
                "08_identical_agents", "Fig. 1",
                "the same on VIME's sparser HalfCheetah reward (share of seeds that find it)",
            ))  # fmt: skip
    # The baselines as the authors' baselines.py trains them (the plans
    # authors-baselines-*.toml say which settings, and where they come from).
    authors = {"cartpole": ("trpo", "ppo"), "mountaincar": ("trpo",)}
    for task, baselines in authors.items():
        for ours in ("ours", "surprise"):
            for baseline in baselines:
                rows.append(Claim(
                    "C1 baselines fail (authors' baseline settings)", task, "teacher", ours,
                    f"{baseline}/authors", "teacher_return", 1, MARGINS[task],
                    "08_identical_agents", "Fig. 1",
                    "TRPO and PPO earn low returns when trained as the authors' baselines",
                ))  # fmt: skip
    return rows


def _c2_to_c4() -> list[Claim]:
    pairs = {
        "mountaincar-power": "mountaincar",
        "cartpole-xlimit": "cartpole",
        "cartpole-polemass": "cartpole",
        "halfcheetah-headangle": "halfcheetah",
    }
    rows = []
    for task, margin in pairs.items():
        # The paper's text excepts MountainCar from the Students' gain.
        gain = 0 if task == "mountaincar-power" else 1
        rows.append(Claim(
            "C2 Student gains" if gain else "C2 Students alike", task, "student", "ours",
            "surprise", "student_return", gain, MARGINS[margin],
            "09_heterogeneous_students", "Fig. 2",
            "the balancing Teacher's Student earns more" if gain
            else "no gain for the Student on MountainCar (the one exception the text makes)",
        ))  # fmt: skip
    for task, margin in pairs.items():
        rows.append(Claim(
            "C2 Teachers alike", task, "teacher", "ours", "surprise", "teacher_return", 0,
            MARGINS[margin], "09_heterogeneous_students", "Fig. 2",
            "the two Teachers' returns differ little",
        ))  # fmt: skip
    rows.append(Claim(
        "C3 larger forces", "mountaincar-power", "teacher", "ours", "surprise",
        "teacher_mean_abs_action", 1, MARGINS["force"], "10_what_the_teacher_shows", "Fig. 3",
        "the balancing Teacher demonstrates larger forces to the weaker Student",
    ))  # fmt: skip
    rows.append(Claim(
        "C4 heavier weight", "halfcheetah-headangle", "student", "ours/eta0_student=0.005",
        "ours", "student_return", 1, MARGINS["halfcheetah"], "11_weighing_surprises", "Fig. 4",
        # The surprise maximiser ignores eta0_S, so both weights share one rival
        # arm and the widening of the gap is exactly this difference.
        "a larger eta0_S (0.005 against 0.001) widens the Student's lead over the "
        "surprise maximiser's",
    ))  # fmt: skip
    return rows


#: Every comparison the book tests, in the order of the verdict table. The
#: sequential sweep plans read their arms, statistics, directions and margins
#: from here; extend it by appending :class:`Claim` rows.
CLAIMS: tuple[Claim, ...] = tuple(_c1() + _c2_to_c4())
