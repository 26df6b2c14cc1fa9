"""``python -m zo_field.launch``: the same as ``zo-launch``."""

import sys

from zo_field.launch.launcher import main

sys.exit(main())
