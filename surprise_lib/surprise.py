"""The two surprises, their weights and the shaped reward: the public name the design lists for
:mod:`surprise_lib.learning.surprise`, which holds them."""

from surprise_lib.learning.surprise import *  # noqa: F403
from surprise_lib.learning.surprise import __all__  # noqa: F401
