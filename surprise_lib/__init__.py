"""Surprise-balanced teaching of heterogeneous agents.

A reimplementation of Clark, Ryu and Mehr, *Adaptive Teaching in Heterogeneous
Agents: Balancing Surprise in Sparse Reward Scenarios* (L4DC 2024). Importing
the package registers the sparse-reward environments with gymnasium.
"""

from surprise_lib import envs  # noqa: F401  (registers the environments)

__version__ = "0.1.0"
