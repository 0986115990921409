"""python -m cdpr_bringup == cdpr."""

import sys

from .cli import main

sys.exit(main())
