"""Result folders and their loader (``load``).

The short name the design lists for :mod:`surprise_lib.experiments.results`:
``surprise_lib.results`` is that module itself, the same object (every name in
it, and every patch of it, is shared), not a copy of its names.
"""

import sys

from surprise_lib.experiments import results as _module

sys.modules[__name__] = _module
