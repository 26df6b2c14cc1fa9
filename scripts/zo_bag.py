#!/usr/bin/env python3
"""``zo-bag info|recover BAG`` (see zo_field.bag.tools)."""

import sys

from zo_field.bag.tools import main

if __name__ == "__main__":
    sys.exit(main())
