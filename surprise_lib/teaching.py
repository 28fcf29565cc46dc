"""The Teacher-Student loop: the public name the design lists for
:mod:`surprise_lib.engine.teaching`, which holds them."""

from surprise_lib.engine.teaching import *  # noqa: F403
from surprise_lib.engine.teaching import __all__  # noqa: F401
