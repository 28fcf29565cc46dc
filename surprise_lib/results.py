"""Result folders and their loader: the public name the design lists for
:mod:`surprise_lib.experiments.results`, which holds them."""

from surprise_lib.experiments.results import *  # noqa: F403
from surprise_lib.experiments.results import __all__  # noqa: F401
