#!/usr/bin/env python3
"""Figures and metrics from a bag alone (see zo_field.analysis.report); same as ``zo-report``."""

import sys

from zo_field.analysis.report import main

if __name__ == "__main__":
    sys.exit(main())
