"""Surprise-balanced teaching of heterogeneous agents.

A reimplementation of Clark, Ryu and Mehr, *Adaptive Teaching in Heterogeneous
Agents: Balancing Surprise in Sparse Reward Scenarios* (L4DC 2024). Importing
the package registers the sparse-reward environments with gymnasium.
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
