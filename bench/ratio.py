"""Goal 1 alone: ``python -m bench.ratio [ROUNDS] [ITERATIONS]``.

The default lockstep over its own graph (lockstep/skeleton), and the graph doing the
product's essential work over the graph (essential/skeleton), measured as the whole bench
does (:func:`bench.suite.launch`, :func:`bench.suite.skeleton`), in ROUNDS rounds
(default 6) of ITERATIONS iterations (default 1000): each round the lockstep, the graph,
the graph with the essential work, one right after the other, and this host's speed (the
fixed loop of :func:`bench.suite.host_speed`) before each. It prints a line per round and
the medians of the rounds' ratios, in a few minutes instead of the bench's twenty: on this
shared host the speed changes by up to 2x within one round, so one round's ratio says
little, and a median of many says more.
"""

from __future__ import annotations

import sys

from bench import suite


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    try:
        rounds = int(args[0]) if args else 6
        iterations = int(args[1]) if len(args) > 1 else suite.GRAPH_ITERATIONS
    except ValueError:
        print(f"bench.ratio: ROUNDS and ITERATIONS must be integers, got {args}",
              file=sys.stderr)
        return 2
    if rounds < 1 or iterations < 10:
        print(f"bench.ratio: ROUNDS must be >= 1 and ITERATIONS >= 10, got {rounds} and "
              f"{iterations}", file=sys.stderr)
        return 2
    lock, graph, work = [], [], []
    for r in range(rounds):
        speed = [suite.host_speed()]
        lock.append(suite.launch(suite.DEFAULT_DOC, iterations)["ips"])
        speed.append(suite.host_speed())
        graph.append(suite.skeleton("events", iterations)[0])
        speed.append(suite.host_speed())
        work.append(suite.skeleton("events", iterations, essential=True)[0])
        print(f"round {r + 1}: lockstep {lock[-1]:.1f} it/s, skeleton {graph[-1]:.1f}, "
              f"essential {work[-1]:.1f}; lockstep/skeleton {lock[-1] / graph[-1]:.2f}, "
              f"essential/skeleton {work[-1] / graph[-1]:.2f}; host loop "
              f"{', '.join(f'{s:.2f}' for s in speed)} s", flush=True)
    bare, bare_each = suite.paired(lock, graph)
    essential, _ = suite.paired(work, graph)
    print(f"lockstep/skeleton: {bare:.2f} (median of {rounds} rounds, "
          f"{min(bare_each):.2f}-{max(bare_each):.2f}; goal 0.85); essential/skeleton: "
          f"{essential:.2f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
