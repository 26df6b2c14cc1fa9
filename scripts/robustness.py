#!/usr/bin/env python3
"""Robustness tables of the reference simulator (the figures of docs/robustness.md).

    python scripts/robustness.py [--seeds 20] [--workers 2]

1. The certificates over seeds: on the paper's ring (``hexagon``, 6 agents) and hexagon
   with centre (7), the fraction of agent-iterations whose recursive bound is finite, the
   bound violations, and the agents inside Prop. 1's neighbourhood.
2. The ratio barrier against the additive one on a 19-agent lattice from a crowded random
   start, the minimiser on a waypoint path: when the group forms and tracks, and how well.
3. Two agents that start at one point (and two 1e-9 apart): when they part.

``--crawl`` prints instead how far a formed 19-lattice's centroid is from the minimiser
after 0, 1000, 2000, 4000 and 8000 iterations, from start boxes 32 to 201 units away, with
the paper's λ rule and with ``potential`` (seed 0, batch engine).

Every run is the default scenario with the changes named in the table, 3000 iterations.
"""

from __future__ import annotations

import argparse
import copy
import sys
from multiprocessing import Pool
from typing import Any

import numpy as np
import yaml

from zo_field import sim
from zo_field.world import scenario

DEFAULT: dict[str, Any] = yaml.safe_load(scenario.builtin("default").read_text())
LATTICE = {"formation": {"shape": "lattice", "rings": 2, "side": 4.0},
           "path": {"kind": "waypoints", "waypoints": [[0, 0], [20, 0], [20, 1], [0, 1]],
                    "speed": 0.05},
           "initial": {"kind": "random_box", "low": [-30, -30], "high": [-5, -5],
                       "min_separation": 2.0}}


def _doc(shape: str, seed: int, potential: str = "barrier", lattice: bool = False
         ) -> dict[str, Any]:
    doc = copy.deepcopy(DEFAULT)
    doc["seed"] = seed
    doc["algorithm"]["potential"] = potential
    if lattice:
        doc["formation"] = dict(LATTICE["formation"])
        doc["field"]["path"] = dict(LATTICE["path"])
        doc["initial"] = dict(LATTICE["initial"])
    else:
        doc["formation"]["shape"] = shape
    return doc


def _run(job: tuple[str, int, str, bool]) -> dict[str, Any]:
    shape, seed, potential, lattice = job
    sc = scenario.parse(_doc(shape, seed, potential, lattice))
    res = sim.simulate(sc)
    m = sim.metrics(res, sc)
    m["prop1_inside"] = sum(r["inside"] for r in m["prop1"] or [])
    return {"shape": shape, "seed": seed, "potential": potential, "n": sc.n,
            **{k: m[k] for k in ("bound_certified_fraction", "bound_violations", "mean_error",
                                 "mean_centroid_distance", "formed_at", "tracking_at",
                                 "min_pairwise_distance", "prop1_inside")}}


def _parting(offset: float) -> int | None:
    doc = copy.deepcopy(DEFAULT)
    pos = scenario.parse(doc).initial.copy()
    pos[1] = pos[0] + [offset, 0.0]
    doc["iterations"] = 200
    doc["initial"] = {"kind": "given", "positions": pos.tolist()}
    sc = scenario.parse(doc)
    res = sim.simulate(sc)
    dist = np.linalg.norm(res.x[:, 0] - res.x[:, 1], axis=1)
    apart = np.flatnonzero(dist > sc.agent.potential.r_safe)
    return int(apart[0]) if apart.size else None


CRAWL_BOXES = ((-30.0, -5.0), (-55.0, -30.0), (-80.0, -55.0), (-150.0, -125.0))
CRAWL_AT = (0, 1000, 2000, 4000, 8000)


def crawl() -> list[str]:
    """The crawl table (see the module docstring)."""
    out = ["| start box | λ rule | " + " | ".join(f"k = {k}" for k in CRAWL_AT) + " |",
           "|---|---|" + "---|" * len(CRAWL_AT)]
    for weight in ("paper", "potential"):
        for lo, hi in CRAWL_BOXES:
            doc = yaml.safe_load(scenario.builtin("lattice").read_text())
            doc["algorithm"]["weight"] = weight
            doc["initial"] = {"kind": "random_box", "low": [lo, lo], "high": [hi, hi],
                              "min_separation": 2.0}
            doc["iterations"] = CRAWL_AT[-1]
            sc = scenario.parse(doc)
            res = sim.simulate(sc, engine="batch")
            dist = np.linalg.norm(res.x.mean(axis=1) - res.x_star, axis=1)
            out.append(f"| [{lo:g}, {hi:g}]² | {weight} | "
                       + " | ".join(f"{dist[k]:.1f}" for k in CRAWL_AT) + " |")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--crawl", action="store_true", help="print the crawl table only")
    args = p.parse_args(argv)
    if args.crawl:
        print("\n".join(crawl()))
        return 0
    seeds = range(args.seeds)
    jobs = [(s, k, "barrier", False) for s in ("hexagon", "hexagon_centre") for k in seeds]
    jobs += [("lattice19", k, pot, True) for k in seeds for pot in ("barrier", "additive")]
    with Pool(args.workers) as pool:
        rows = pool.map(_run, jobs)
    out = ["## 1. Certificates over seeds", "",
           f"{args.seeds} seeds each. Certified fraction: agent-iterations whose recursive bound "
           "is finite.", "",
           "| formation | n | certified fraction (min, mean) | bound violations | inside Prop. 1 |",
           "|---|---|---|---|---|"]
    for shape in ("hexagon", "hexagon_centre"):
        rs = [r for r in rows if r["shape"] == shape]
        cf = [r["bound_certified_fraction"] for r in rs]
        out.append(f"| {shape} | {rs[0]['n']} | {min(cf):.5f}, {np.mean(cf):.5f} | "
                   f"{sum(r['bound_violations'] for r in rs)} | "
                   f"{sum(r['prop1_inside'] for r in rs)} of {sum(r['n'] for r in rs)} |")
    out += ["", "## 2. Ratio barrier against additive barrier, 19-agent lattice", "",
            "| potential | formed at (median, max) | tracking at (median, max; never) | "
            "steady mean f − f* (median) | centroid distance (max) | min distance (min) |",
            "|---|---|---|---|---|---|"]
    for pot in ("barrier", "additive"):
        rs = [r for r in rows if r["shape"] == "lattice19" and r["potential"] == pot]
        formed = [r["formed_at"] for r in rs if r["formed_at"] is not None]
        tracking = [r["tracking_at"] for r in rs if r["tracking_at"] is not None]

        def med_max(v: list[int]) -> str:
            return f"{np.median(v):.0f}, {max(v)}" if v else "never"

        out.append(f"| {pot} | {med_max(formed)} ({len(rs) - len(formed)} never) | "
                   f"{med_max(tracking)}; {len(rs) - len(tracking)} | "
                   f"{np.median([r['mean_error'] for r in rs]):.1f} | "
                   f"{max(r['mean_centroid_distance'] for r in rs):.3g} | "
                   f"{min(r['min_pairwise_distance'] for r in rs):.3f} |")
    out += ["", "## 3. Coincident starts", "", "| agents 0 and 1 start | apart (> r_safe) at |",
            "|---|---|"]
    for offset, label in ((0.0, "at one point"), (1e-9, "1e-9 apart")):
        out.append(f"| {label} | iteration {_parting(offset)} |")
    print("\n".join(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
