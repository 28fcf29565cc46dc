"""The two surprises, their weights and the shaped reward.

The short name the design lists for :mod:`surprise_lib.learning.surprise`:
``surprise_lib.surprise`` is that module itself, the same object (every name in
it, and every patch of it, is shared), not a copy of its names.
"""

import sys

from surprise_lib.learning import surprise as _module

sys.modules[__name__] = _module
