#!/usr/bin/env python3
"""Start a scenario as separate processes (see zo_field.launch.launcher); same as ``zo-launch``."""

import sys

from zo_field.launch.launcher import main

if __name__ == "__main__":
    sys.exit(main())
