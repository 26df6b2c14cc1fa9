"""Command-line entry points of the reference simulator (console scripts).

``zo-sim [SCENARIO]``: one run of one method, with ``summary.json`` and two figures.
``zo-reproduce [SCENARIO]``: the paper's figures, the table over seeds, the claims.

A bad scenario file exits with status 2 and a message naming the key and the value.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from zo_field import sim
from zo_field.analysis import figures, paper
from zo_field.world.scenario import (
    Scenario,
    ScenarioError,
    apply_overrides,
    check_resources,
    locate,
    parse,
    read_document,
)


def _scenario_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", default=None,
                   help="scenario YAML (default: the packaged default.yaml)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one scenario value, e.g. --set algorithm.c=50 (repeatable)")


def _load(path: str | None, settings: list[str], iterations: int | None) -> Scenario:
    """The scenario with its overrides, parsed once and checked against this machine
    (ScenarioError names key and value)."""
    src = locate(path)
    sc = parse(apply_overrides(read_document(src), settings), source=str(src))
    if iterations is not None:
        sc = sc.replace(iterations=iterations)
    check_resources(sc)
    return sc


def sim_main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="zo-sim", description=__doc__.splitlines()[2])
    _scenario_arg(p)
    p.add_argument("--method", default="paper", choices=sorted(sim.METHODS))
    p.add_argument("--engine", default="agent", choices=sim.ENGINES,
                   help="agent: each agent's step as the nodes run it (bit-exact, default); "
                        "batch: every agent at once (equal to rounding, faster for large n)")
    p.add_argument("--iterations", type=int, default=None)
    p.add_argument("--out", type=Path, default=None, help="output folder (default runs/NAME-sim)")
    args = p.parse_args(argv)
    try:
        sc = _load(args.scenario, args.set, args.iterations)
    except ScenarioError as exc:
        print(f"zo-sim: {exc}", file=sys.stderr)
        return 2
    out = args.out or Path("runs") / f"{sc.name}-sim"
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    try:
        res = sim.simulate(sc, args.method, engine=args.engine)
    except ValueError as exc:
        print(f"zo-sim: {exc}", file=sys.stderr)
        return 2
    elapsed = time.perf_counter() - t0
    m = sim.metrics(res, sc)
    m["wall_seconds"] = elapsed
    m["engine"] = args.engine
    figures.trajectories(out / "trajectories.png", res.x, res.x_star, sc.formation.edges(),
                         f"{sc.name}: {args.method}")
    figures.error_vs_bound(out / "error.png", res.error, res.bound, f"{sc.name}: {args.method}")
    (out / "summary.json").write_text(json.dumps(paper.clean_json(m), indent=2))
    print(json.dumps(paper.clean_json(m), indent=2))
    print(f"zo-sim: wrote {out}/summary.json, trajectories.png, error.png")
    return 0


def reproduce_main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="zo-reproduce",
                                description="Regenerate the paper's figures, table and claims.")
    _scenario_arg(p)
    p.add_argument("--seeds", type=int, default=5, help="number of seeds (0..N-1)")
    p.add_argument("--iterations", type=int, default=None)
    p.add_argument("--methods", default=",".join(sim.METHODS),
                   help="comma-separated methods to tabulate")
    p.add_argument("--out", type=Path, default=Path("runs/paper"))
    p.add_argument("--strict", action="store_true", help="exit 1 if a claim fails")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help="worker processes (default: one per core); the results do not "
                        "depend on it")
    args = p.parse_args(argv)
    methods = [m for m in args.methods.split(",") if m]
    unknown = [m for m in methods if m not in sim.METHODS]
    if unknown:
        print(f"zo-reproduce: unknown method {unknown[0]!r}; known: {sorted(sim.METHODS)}",
              file=sys.stderr)
        return 2
    if args.seeds < 1:
        print(f"zo-reproduce: --seeds must be ≥ 1, got {args.seeds}", file=sys.stderr)
        return 2
    if args.jobs < 1:
        print(f"zo-reproduce: --jobs must be ≥ 1, got {args.jobs}", file=sys.stderr)
        return 2
    try:
        sc = _load(args.scenario, args.set, args.iterations)
    except ScenarioError as exc:
        print(f"zo-reproduce: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    claims = paper.reproduce(sc, args.out, seeds=list(range(args.seeds)), methods=methods,
                             jobs=args.jobs)
    print((args.out / "table.md").read_text())
    print(f"zo-reproduce: wrote {args.out} in {time.perf_counter() - t0:.0f} s")
    if args.strict and not all(c.holds for c in claims):
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(sim_main())
