"""The Teacher-Student loop (``TeachingConfig``, ``run``, ``run_batch``).

The short name the design lists for :mod:`surprise_lib.engine.teaching`:
``surprise_lib.teaching`` is that module itself, the same object (every name in
it, and every patch of it, is shared), not a copy of its names.
"""

import sys

from surprise_lib.engine import teaching as _module

sys.modules[__name__] = _module
