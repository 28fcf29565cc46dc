"""Draw the Teacher-Student framework diagram of the introduction.

Run from the repository root (the PNG is committed; rerun after editing):

    .venv/bin/python book/figures/make_diagram.py
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch  # noqa: E402

# Teacher and Student keep these colours on every page of the book (as in chapter 1).
TEACHER = "#1f77b4"
STUDENT = "#d62728"
NEUTRAL = "#4d4d4d"

OUT = Path(__file__).with_name("framework.png")


def box(ax, xy, text, color, width=2.9, height=0.95, fontsize=11, fill_alpha=0.12):
    """A rounded box centred on xy with text inside."""
    x, y = xy
    patch = FancyBboxPatch(
        (x - width / 2, y - height / 2),
        width,
        height,
        boxstyle="round,pad=0.02,rounding_size=0.15",
        linewidth=1.8,
        edgecolor=color,
        facecolor=matplotlib.colors.to_rgba(color, fill_alpha),
    )
    ax.add_patch(patch)
    ax.text(x, y, text, ha="center", va="center", fontsize=fontsize, color="black")


def arrow(ax, start, end, color=NEUTRAL, rad=0.0, both=False):
    """An arrow from point start to point end (data coordinates)."""
    ax.add_patch(
        FancyArrowPatch(
            start,
            end,
            arrowstyle="<|-|>" if both else "-|>",
            mutation_scale=16,
            linewidth=1.6,
            color=color,
            connectionstyle=f"arc3,rad={rad}",
            shrinkA=0,
            shrinkB=0,
        )
    )


def label(ax, x, y, text, color=NEUTRAL, **kw):
    """Small annotation text."""
    kw.setdefault("ha", "center")
    kw.setdefault("va", "center")
    ax.text(x, y, text, fontsize=9.5, color=color, **kw)


def draw() -> plt.Figure:
    """The whole diagram: two agents, their models, and the Teacher's reward."""
    fig, ax = plt.subplots(figsize=(11, 6.0))
    ax.set_xlim(0, 11)
    ax.set_ylim(-0.35, 5.85)
    ax.axis("off")

    xt, xs, xc = 1.9, 9.1, 5.5  # Teacher column, Student column, centre
    y_env, y_pol, y_mod = 4.6, 2.75, 0.8
    w, h = 2.5, 0.95  # agent boxes
    gap = 0.04  # arrows stop this short of a box edge

    ax.text(xt, 5.55, "Teacher", ha="center", fontsize=14, weight="bold", color=TEACHER)
    ax.text(xs, 5.55, "Student", ha="center", fontsize=14, weight="bold", color=STUDENT)

    box(ax, (xt, y_env), "Teacher environment\ntrue dynamics $P_T$", TEACHER, w, h)
    box(ax, (xs, y_env), "Student environment\ntrue dynamics $P_S$", STUDENT, w, h)
    box(ax, (xt, y_pol), r"Teacher policy $\pi_T$", TEACHER, w, h)
    box(ax, (xs, y_pol), r"Student policy $\pi_S$", STUDENT, w, h)
    box(ax, (xt, y_mod), "Teacher model\n" + r"$P_{\phi_T}(s'\,|\,s,a)$", TEACHER, w, h)
    box(ax, (xs, y_mod), "Student model\n" + r"$P_{\phi_S}(s'\,|\,s,a)$", STUDENT, w, h)

    # The shaped reward: its Teacher-surprise line in the Teacher's colour, its
    # Student-surprise line in the Student's.
    wr, hr = 3.0, 1.35
    box(ax, (xc, y_mod), "", NEUTRAL, wr, hr, fill_alpha=0.06)
    ax.text(
        xc,
        y_mod + 0.38,
        "Teacher's shaped reward",
        ha="center",
        va="center",
        fontsize=10.5,
    )
    ax.text(
        xc,
        y_mod + 0.0,
        r"$r_e\ +\ \eta_T\,[-\log P_{\phi_T}(s'|s,a)]$",
        ha="center",
        va="center",
        fontsize=10.5,
        color=TEACHER,
    )
    ax.text(
        xc,
        y_mod - 0.38,
        r"$-\ \eta_S\,\mathrm{KL}(P_{\phi_T}\,\|\,P_{\phi_S})$",
        ha="center",
        va="center",
        fontsize=10.5,
        color=STUDENT,
    )

    # Each agent acts in its own environment.
    arrow(ax, (xt, y_pol + h / 2 + gap), (xt, y_env - h / 2 - gap), TEACHER, both=True)
    label(ax, xt + 0.15, 3.67, "rollouts $(s, a, r_e, s')$", TEACHER, ha="left")
    arrow(ax, (xs, y_pol + h / 2 + gap), (xs, y_env - h / 2 - gap), STUDENT, both=True)
    label(ax, xs - 0.15, 3.67, "rollouts $(s, a, r_e, s')$", STUDENT, ha="right")

    # Each agent fits its dynamics model to its own transitions.
    x_left, x_right = xt - w / 2 - 0.2, xs + w / 2 + 0.2
    arrow(ax, (x_left, y_env), (x_left, y_mod), TEACHER)
    label(
        ax,
        x_left - 0.17,
        y_pol,
        "fit on its transitions (Gaussian NLL)",
        TEACHER,
        rotation=90,
    )
    arrow(ax, (x_right, y_env), (x_right, y_mod), STUDENT)
    label(
        ax,
        x_right + 0.17,
        y_pol,
        "fit on its transitions (Gaussian NLL)",
        STUDENT,
        rotation=270,
    )

    # Both models feed the Teacher's intrinsic reward ...
    arrow(ax, (xt + w / 2 + gap, y_mod), (xc - wr / 2 - gap, y_mod), TEACHER)
    label(
        ax, (xt + w / 2 + xc - wr / 2) / 2, y_mod + 0.42, "Teacher\nsurprise", TEACHER
    )
    arrow(ax, (xs - w / 2 - gap, y_mod), (xc + wr / 2 + gap, y_mod), STUDENT)
    label(
        ax, (xs - w / 2 + xc + wr / 2) / 2, y_mod + 0.42, "Student\nsurprise", STUDENT
    )
    # ... which the Teacher maximises with TRPO ...
    arrow(
        ax, (xc - 0.9, y_mod + hr / 2 + gap), (xt + 0.7, y_pol - h / 2 - gap), rad=-0.2
    )
    label(ax, 3.75, 2.1, "TRPO step")
    # ... and the Student copies the Teacher's demonstrations.
    arrow(ax, (xt + w / 2 + gap, y_pol), (xs - w / 2 - gap, y_pol))
    label(ax, xc, y_pol + 0.2, "demonstrations $(s, a)$")
    label(ax, xc, y_pol - 0.25, "behaviour cloning")

    label(
        ax,
        xc,
        -0.25,
        r"$\eta = \eta_0\,/\max(1, \mathrm{mean}\ r_e)$, "
        "each from its own agent's batch",
    )
    fig.tight_layout(pad=0.2)
    return fig


def main() -> None:
    fig = draw()
    fig.savefig(OUT, dpi=110)
    print(f"wrote {OUT.name}")


if __name__ == "__main__":
    main()
