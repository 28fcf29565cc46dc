"""Reading the runs: the claims, their verdicts and their readings.

The verdict table is :func:`claims` (from :mod:`surprise_lib.analysis.verdicts`,
re-exported here with the rest of that module's public names, as the design
lists it).
"""

from surprise_lib.analysis.verdicts import *  # noqa: F403
from surprise_lib.analysis.verdicts import __all__  # noqa: F401
