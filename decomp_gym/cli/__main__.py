"""``python -m decomp_gym.cli``: the same command as ``decomp-gym``."""

import sys

from . import main

sys.exit(main())
