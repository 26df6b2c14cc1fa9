#!/usr/bin/env python3
"""Run every benchmark and write docs/benchmarks.md (see zo_field.bench)."""

import sys

from zo_field.bench import main

if __name__ == "__main__":
    sys.exit(main())
