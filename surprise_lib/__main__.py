"""``python -m surprise_lib``: the same command line as ``surprise-lib``."""

import sys

from surprise_lib.cli import main

sys.exit(main())
