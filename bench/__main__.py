"""``python -m bench [--quick]``: every benchmark; writes docs/benchmarks.md."""

import sys

from bench.suite import main

if __name__ == "__main__":
    sys.exit(main())
