"""Surprise-balanced teaching of heterogeneous agents.

A reimplementation of Clark, Ryu and Mehr, *Adaptive Teaching in Heterogeneous
Agents: Balancing Surprise in Sparse Reward Scenarios* (L4DC 2024). Importing
the package registers the sparse-reward environments with gymnasium.
"""

import os
import sys

# MuJoCo renders off-screen through EGL on a machine with no display; a user
# who set MUJOCO_GL themselves keeps their choice.
if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")

from surprise_lib import envs  # noqa: E402, F401  (registers the environments)

__version__ = "0.1.0"
