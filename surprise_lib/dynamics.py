"""The learned dynamics models: the public name the design lists for
:mod:`surprise_lib.learning.dynamics`, which holds them."""

from surprise_lib.learning.dynamics import *  # noqa: F403
from surprise_lib.learning.dynamics import __all__  # noqa: F401
