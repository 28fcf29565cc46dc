"""The learned dynamics models (``GaussianDynamics``).

The short name the design lists for :mod:`surprise_lib.learning.dynamics`:
``surprise_lib.dynamics`` is that module itself, the same object (every name in
it, and every patch of it, is shared), not a copy of its names.
"""

import sys

from surprise_lib.learning import dynamics as _module

sys.modules[__name__] = _module
