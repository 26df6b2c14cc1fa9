#!/usr/bin/env python3
"""Replay a bag with its recorded timing (see zo_field.bag.replay); same as ``zo-replay``."""

import sys

from zo_field.bag.replay import main

if __name__ == "__main__":
    sys.exit(main())
