"""Surprise-balanced teaching of heterogeneous agents.

A reimplementation of Clark, Ryu and Mehr, *Adaptive Teaching in Heterogeneous
Agents: Balancing Surprise in Sparse Reward Scenarios* (L4DC 2024). Importing
the package registers the sparse-reward environments with gymnasium.

The library is built in layers; a module imports only from its own layer or
the layers above it in this list (``tests/test_structure.py`` checks it):

1. ``core``: settings as data, argument checks, seeding, per-seed statistics.
2. ``envs``: the sparse-reward environments and their heterogeneity knobs.
3. ``learning``: networks, dynamics models, the two surprises, and the updates
   (TRPO, PPO, the value fit, behaviour cloning), each over a member axis.
4. ``engine``: a run's configuration, the batched sampler, the members of a
   batch and the one epoch loop (``run``, ``run_batch``).
5. ``experiments``: sweeps, plans, the runner and its backends, result folders,
   re-making a run.
6. ``analysis``: the claims, their verdicts and their readings.
7. ``chapters``: what only the book uses: figures, animations, sliders, the
   text a chapter generates.

The names the design lists keep short paths here: :mod:`surprise_lib.teaching`,
:mod:`surprise_lib.dynamics`, :mod:`surprise_lib.surprise`,
:mod:`surprise_lib.results` and :func:`surprise_lib.analysis.claims`; the command
line is :mod:`surprise_lib.cli`.
"""

import os
import sys

# On a machine with no display, render off-screen: MuJoCo through EGL, and
# pygame (the classic-control renderer, which only draws into memory for
# rgb_array) with SDL's dummy video driver, which also keeps SDL from
# complaining about a missing display. Settings made by the user win.
if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

from surprise_lib import envs  # noqa: E402, F401  (registers the environments)

__version__ = "0.1.0"
