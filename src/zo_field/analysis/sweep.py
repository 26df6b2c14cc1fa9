"""``zo-sweep``: a scenario over seeds and a grid of overrides, in parallel, with a verdict.

    zo-sweep [SCENARIO] --seeds N [--set KEY=V1,V2 …] [--methods paper,no_formation]
             [--engine batch|agent] [--iterations K] [--no-certify] [--jobs J] [--out DIR]

Every combination of the ``--set`` values (each ``KEY=V1,V2,…`` is read as the YAML list
``[V1, V2, …]``, so ``--set initial.low=[-30,-30],[-130,-130]`` gives two lists) runs for
each seed and method in worker processes (one per core by default). Each run leaves
``DIR/runs/<key>.json``; a re-run skips the runs already there, so an interrupted sweep
goes on where it stopped. ``DIR/table.md`` and ``DIR/summary.json`` say, per combination
and method, over the seeds:

* **formed**: ``in_shape_at`` is reached (every agent within half the shortest desired
  neighbour distance of its slot of the desired shape on the group's centroid, to the end);
* **tracked**: ``tracking_at`` is reached (the centroid within the formation side of the
  minimiser, to the end);
* **no collision**: no two agents ever closer than r_safe;
* **certified**: the mean fraction of agent-iterations with a finite recursive bound;
* **error / no formation**: the run's steady mean error over no formation control's on the
  same seed (needs the method ``no_formation``), worst seed;
* **error / shape**: the steady mean error over the desired shape's own (``shape_error``),
  worst seed.

A combination **succeeds** when on every seed the paper's method forms, tracks, never
collides, beats no formation control and stays within 1.5 times the shape's error.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from zo_field import sim
from zo_field.analysis.paper import clean_json
from zo_field.world.scenario import (
    ScenarioError,
    apply_overrides,
    check_resources,
    locate,
    parse,
    read_document,
)

#: The largest steady error, as a multiple of the desired shape's own, that succeeds.
SHAPE_FACTOR = 1.5


@dataclass(frozen=True)
class Run:
    """One run of a sweep: overrides (``KEY=VALUE`` strings), seed and method."""

    settings: tuple[str, ...]
    seed: int
    method: str

    def key(self, common: dict[str, Any]) -> str:
        text = json.dumps({"set": self.settings, "seed": self.seed, "method": self.method,
                           **common}, sort_keys=True)
        return hashlib.sha1(text.encode()).hexdigest()[:16]


def grid(sets: list[str]) -> list[tuple[str, ...]]:
    """Every combination of ``KEY=V1,V2`` values, as tuples of ``KEY=VALUE`` overrides.

    Raises:
        ScenarioError: For a setting without ``=`` or whose values are not YAML.
    """
    axes = []
    for s in sets:
        key, eq, values = s.partition("=")
        if not eq or not key:
            raise ScenarioError(f"--set needs KEY=V1,V2,…, got {s!r}")
        try:
            parsed = yaml.safe_load(f"[{values}]")
        except yaml.YAMLError as exc:
            raise ScenarioError(f"--set {key}: values {values!r} are not YAML ({exc})") from exc
        axes.append([f"{key}={json.dumps(v)}" for v in parsed])
    return [tuple(c) for c in itertools.product(*axes)] if axes else [()]


def _one(source: str, run: Run, common: dict[str, Any]) -> dict[str, Any]:
    """Run one simulation in a worker; returns its row."""
    doc = apply_overrides(read_document(Path(source)), list(run.settings))
    sc = parse(doc, source=source).replace(seed=run.seed)
    if common["iterations"]:
        sc = sc.replace(iterations=common["iterations"])
    t0 = time.perf_counter()
    res = sim.simulate(sc, run.method, engine=common["engine"] if run.method in
                       sim.BATCH_METHODS else "agent", certify=common["certify"])
    m = sim.metrics(res, sc)
    keep = ("mean_error", "mean_centroid_distance", "min_pairwise_distance", "formed_at",
            "in_shape_at", "tracking_at", "shape_error", "error_to_shape",
            "bound_certified_fraction", "bound_violations", "iterations")
    return {"settings": list(run.settings), "seed": run.seed, "method": run.method,
            "n": sc.n, "r_safe": sc.agent.potential.r_safe,
            "seconds": time.perf_counter() - t0, **{k: m[k] for k in keep}}


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per combination and method: the verdicts of the module docstring."""
    by: dict[tuple[tuple[str, ...], str], list[dict[str, Any]]] = {}
    for r in rows:
        by.setdefault((tuple(r["settings"]), r["method"]), []).append(r)
    base = {(tuple(r["settings"]), r["seed"]): r["mean_error"] for r in rows
            if r["method"] == "no_formation"}
    out = []
    for (settings, method), rs in sorted(by.items()):
        rs.sort(key=lambda r: r["seed"])
        ratios = [r["mean_error"] / base[(settings, r["seed"])] for r in rs
                  if (settings, r["seed"]) in base and base[(settings, r["seed"])] > 0]
        entry = {
            "settings": list(settings), "method": method, "seeds": len(rs), "n": rs[0]["n"],
            "formed": sum(r["in_shape_at"] is not None for r in rs),
            "tracked": sum(r["tracking_at"] is not None for r in rs),
            "no_collision": sum(r["min_pairwise_distance"] > r["r_safe"] for r in rs),
            "certified": statistics.mean(r["bound_certified_fraction"] for r in rs),
            "median_error": statistics.median(r["mean_error"] for r in rs),
            "worst_error_to_no_formation": max(ratios) if ratios else None,
            "worst_error_to_shape": max(r["error_to_shape"] for r in rs),
            "median_in_shape_at": _median([r["in_shape_at"] for r in rs]),
            "median_tracking_at": _median([r["tracking_at"] for r in rs]),
        }
        entry["success"] = (entry["formed"] == entry["tracked"] == entry["no_collision"]
                            == len(rs) and entry["worst_error_to_shape"] <= SHAPE_FACTOR
                            and (not ratios or (len(ratios) == len(rs) and max(ratios) < 1.0)))
        out.append(entry)
    return out


def _median(values: list[int | None]) -> float | None:
    got = [v for v in values if v is not None]
    return statistics.median(got) if got else None


def table(summary: list[dict[str, Any]]) -> str:
    """The summary as a markdown table."""
    def f(v: Any) -> str:
        if v is None:
            return "–"
        if isinstance(v, float):
            return f"{v:.3g}"
        return str(v)

    lines = ["| settings | method | n | seeds | formed | tracked | no collision | certified "
             "| median error | worst error / no formation | worst error / shape | median "
             "in shape at | median tracking at | success |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for e in summary:
        lines.append(
            f"| {' '.join(e['settings']) or '(scenario)'} | {e['method']} | {e['n']} | "
            f"{e['seeds']} | {e['formed']} | {e['tracked']} | {e['no_collision']} | "
            f"{e['certified']:.4f} | {f(e['median_error'])} | "
            f"{f(e['worst_error_to_no_formation'])} | {f(e['worst_error_to_shape'])} | "
            f"{f(e['median_in_shape_at'])} | {f(e['median_tracking_at'])} | "
            f"{'yes' if e['success'] else 'no'} |")
    return "\n".join(lines) + "\n"


def _progress(done: int, total: int, skipped: int, t0: float) -> None:
    rate = (done - skipped) / max(time.monotonic() - t0, 1e-9)
    line = f"zo-sweep: {done}/{total} runs ({skipped} already done), {rate:.2f} runs/s"
    if sys.stdout.isatty():
        print("\r" + line.ljust(70), end="", flush=True)
    elif done == total or done % max(1, total // 10) == 0:
        print(line, flush=True)


def sweep(source: Path, runs: list[Run], common: dict[str, Any], out: Path,
          jobs: int) -> list[dict[str, Any]]:
    """Run what is not in ``out/runs`` yet; return every run's row."""
    folder = out / "runs"
    folder.mkdir(parents=True, exist_ok=True)
    rows, todo = [], []
    for run in runs:
        path = folder / f"{run.key(common)}.json"
        if path.exists():
            rows.append(json.loads(path.read_text()))
        else:
            todo.append((run, path))
    t0 = time.monotonic()
    skipped = len(rows)
    _progress(len(rows), len(runs), skipped, t0)
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = {pool.submit(_one, str(source), run, common): path for run, path in todo}
        for fut in as_completed(futures):
            row = clean_json(fut.result())
            tmp = futures[fut].with_suffix(".tmp")
            tmp.write_text(json.dumps(row))
            tmp.replace(futures[fut])  # whole or absent: a killed sweep leaves no half run
            rows.append(row)
            _progress(len(rows), len(runs), skipped, t0)
    if sys.stdout.isatty():
        print()
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="zo-sweep", description=__doc__.splitlines()[0])
    p.add_argument("scenario", nargs="?", default=None,
                   help="scenario YAML, or a packaged one by name (default, lattice, "
                        "polyhedra); default: default")
    p.add_argument("--seeds", type=int, default=20, help="seeds 0..N-1 (default 20)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=V1,V2",
                   help="a grid axis: one scenario key and its values (repeatable)")
    p.add_argument("--methods", default="paper,no_formation",
                   help="comma-separated methods (default paper,no_formation)")
    p.add_argument("--engine", choices=sim.ENGINES, default="batch",
                   help="batch (default; for the methods it runs) or agent")
    p.add_argument("--iterations", type=int, default=0, help="override the iteration count")
    p.add_argument("--no-certify", action="store_true",
                   help="skip the certificates (faster; certified fraction 0)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help="worker processes (default: one per core)")
    p.add_argument("--out", type=Path, default=Path("runs/sweep"))
    args = p.parse_args(argv)

    def bad(msg: str) -> int:
        print(f"zo-sweep: {msg}", file=sys.stderr)
        return 2

    methods = [m for m in args.methods.split(",") if m]
    unknown = [m for m in methods if m not in sim.METHODS]
    if unknown or not methods:
        return bad(f"unknown method {unknown[0] if unknown else args.methods!r}; known: "
                   f"{sorted(sim.METHODS)}")
    if args.seeds < 1:
        return bad(f"--seeds must be ≥ 1, got {args.seeds}")
    if args.jobs < 1:
        return bad(f"--jobs must be ≥ 1, got {args.jobs}")
    if args.iterations < 0:
        return bad(f"--iterations must be ≥ 0, got {args.iterations}")
    source = locate(args.scenario)
    try:
        combos = grid(args.set)
        for settings in combos:  # every combination is valid before anything runs
            sc = parse(apply_overrides(read_document(source), list(settings)),
                       source=str(source))
            check_resources(sc.replace(iterations=args.iterations or sc.iterations))
    except ScenarioError as exc:
        return bad(str(exc))
    common = {"iterations": args.iterations, "engine": args.engine,
              "certify": not args.no_certify}
    runs = [Run(s, seed, m) for s in combos for seed in range(args.seeds) for m in methods]
    rows = sweep(source, runs, common, args.out, args.jobs)
    summary = summarise(rows)
    text = table(summary)
    (args.out / "table.md").write_text(text)
    (args.out / "summary.json").write_text(json.dumps(clean_json(
        {"scenario": str(source), "seeds": args.seeds, "methods": methods, **common,
         "combinations": summary}), indent=2))
    print(text, end="")
    ok = sum(e["success"] for e in summary if e["method"] == "paper")
    total = sum(e["method"] == "paper" for e in summary)
    print(f"zo-sweep: {ok} of {total} combinations succeed; {args.out}/table.md, summary.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
