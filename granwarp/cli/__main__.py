"""``python -m granwarp.cli ARGS``: the same as ``granwarp ARGS``."""

import sys

from . import main

sys.exit(main())
