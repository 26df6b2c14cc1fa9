"""Goal 1 alone: ``python -m bench.ratio [RUNS] [ITERATIONS]``.

The default lockstep over its own graph (lockstep/skeleton), and the graph doing the
product's essential work over the graph (essential/skeleton), measured as the whole bench
does: the three run at once and take turns on the cores (:func:`bench.suite.interleaved`,
:mod:`bench.interleave`), ITERATIONS iterations each (default 3000), RUNS times (default
1). It prints, per run, each one's rate over its turns and the ratios of the turns of each
cycle, in about a minute and a half a run instead of the bench's twenty: on this shared
host the speed changes by up to 2x within seconds, and runs taken one after the other
compare two hosts (their ratios ran from 0.61 to 1.27), turns a fraction of a second apart
one.
"""

from __future__ import annotations

import sys

from bench import interleave, suite


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    try:
        runs = int(args[0]) if args else 1
        iterations = int(args[1]) if len(args) > 1 else suite.INTERLEAVED_ITERATIONS
    except ValueError:
        print(f"bench.ratio: RUNS and ITERATIONS must be integers, got {args}",
              file=sys.stderr)
        return 2
    if runs < 1 or iterations < 100:
        print(f"bench.ratio: RUNS must be >= 1 and ITERATIONS >= 100, got {runs} and "
              f"{iterations}", file=sys.stderr)
        return 2
    for r in range(runs):
        rates = suite.interleaved(iterations)
        pooled = {name: interleave.pooled(turns) for name, turns in rates.items()}
        print(f"run {r + 1}: over their turns lockstep {pooled['lockstep']:.1f} it/s, "
              f"skeleton {pooled['skeleton']:.1f}, essential {pooled['essential']:.1f}",
              flush=True)
        print(f"lockstep/skeleton: "
              f"{interleave.summary(interleave.cycle_ratios(rates, 'lockstep', 'skeleton'))}; "
              f"essential/skeleton: "
              f"{interleave.summary(interleave.cycle_ratios(rates, 'essential', 'skeleton'))}; "
              f"lockstep/essential: "
              f"{interleave.summary(interleave.cycle_ratios(rates, 'lockstep', 'essential'))}; "
              f"goal 0.85", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
