#!/usr/bin/env python3
"""Recompute every recorded command with the core (see zo_field.bag.tools)."""

import sys

from zo_field.bag.tools import verify_main

if __name__ == "__main__":
    sys.exit(verify_main())
