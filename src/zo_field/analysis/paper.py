"""Reproduction of the paper's simulation section: four figures, a table, the claims.

:func:`reproduce` runs the default scenario for several seeds with every method of
:data:`zo_field.sim.METHODS`, draws the paper's four figures for the first seed
(trajectories and per-agent error against its bound, with and without formation
control), and writes ``table.md`` and ``summary.json``. It checks the paper's claims:

1. the group forms before it tracks (``formed_at`` < ``tracking_at``, every seed);
2. every agent's error stays under its recursive bound, eq. (recursive), every step;
3. without formation control the steady-state error is much larger (the paper says
   about ten times; checked as at least 5×, every seed);
4. Theorem 2: once formed, every φ_i ≤ Φ + c;
5. no two agents come closer than the safety distance.
"""

from __future__ import annotations

import json
import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from zo_field import sim
from zo_field.analysis import figures
from zo_field.world.scenario import Scenario

#: Columns of the table, in order: metric key → heading.
COLUMNS = {
    "mean_error": "mean f−f*",
    "max_error": "max f−f*",
    "mean_centroid_distance": "mean ‖x̄−x*‖",
    "min_pairwise_distance": "min pair dist",
    "mean_potential": "mean Σφ",
    "formed_at": "formed at",
    "tracking_at": "tracking at",
    "bound_violations": "bound violations",
}
#: Required ratio of no-formation to formation steady-state error.
NO_FORMATION_RATIO = 5.0


@dataclass
class Claim:
    text: str
    holds: bool
    detail: str


def _fmt(v: Any) -> str:
    if v is None:
        return "never"
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 1e4 else f"{v:.3e}"
    return str(v)


def run_seeds(base: Scenario, seeds: list[int], methods: list[str],
              iterations: int | None = None, jobs: int = 1
              ) -> tuple[dict[str, list[dict[str, Any]]], dict[str, sim.SimResult], Scenario]:
    """Run ``methods`` for each seed; return metrics per method (in the order of
    ``seeds``), and the first seed's results and scenario (for the figures). ``jobs`` > 1
    runs them in that many worker processes, with the same results: each run is its
    scenario's own, seeded by it."""
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    if iterations is not None:
        base = base.replace(iterations=iterations)
    runs = [(base.replace(seed=s), m, s == seeds[0]) for s in seeds for m in methods]
    if jobs > 1 and len(runs) > 1:
        with ProcessPoolExecutor(max_workers=min(jobs, len(runs))) as pool:
            done = list(pool.map(_run_one, *zip(*runs, strict=True)))
    else:
        done = [_run_one(*r) for r in runs]
    table: dict[str, list[dict[str, Any]]] = {m: [] for m in methods}
    first: dict[str, sim.SimResult] = {}
    for (_, m, _), (row, res) in zip(runs, done, strict=True):
        table[m].append(row)
        if res is not None:
            first[m] = res
    return table, first, base.replace(seed=seeds[0])


def _run_one(sc: Scenario, method: str, keep: bool
             ) -> tuple[dict[str, Any], sim.SimResult | None]:
    """One run of :func:`run_seeds`: its metrics, and its result if ``keep``."""
    res = sim.simulate(sc, method)
    row = sim.metrics(res, sc)
    row["seed"] = sc.seed
    return row, res if keep else None


def check_claims(table: dict[str, list[dict[str, Any]]], sc: Scenario) -> list[Claim]:
    """The paper's claims, checked on the per-seed metrics of ``paper`` and
    ``no_formation``."""
    paper, nof = table["paper"], table["no_formation"]
    claims = []
    order = [(r["formed_at"], r["tracking_at"]) for r in paper]
    claims.append(Claim(
        "the group forms before it tracks",
        all(f is not None and t is not None and f < t for f, t in order),
        "formed/tracking at " + ", ".join(f"{_fmt(f)}/{_fmt(t)}" for f, t in order)))
    viol = [r["bound_violations"] for r in paper]
    cert = [r["bound_certified_fraction"] for r in paper]
    claims.append(Claim(
        "every agent's error stays under its recursive bound (eq. recursive)",
        all(v == 0 for v in viol) and all(c == 1.0 for c in cert),
        f"violations per seed {viol}, certified fraction {[round(c, 3) for c in cert]}"))
    ratios = [b["mean_error"] / a["mean_error"] for a, b in zip(paper, nof, strict=True)]
    claims.append(Claim(
        f"without formation control the error is much larger (≥ {NO_FORMATION_RATIO:g}×; "
        "paper: about 10×)",
        all(r >= NO_FORMATION_RATIO for r in ratios),
        "ratio per seed " + ", ".join(f"{r:.1f}×" for r in ratios)))
    limit = sc.agent.phi_bound + sc.agent.c
    phimax = [r["max_potential_after_formed"] for r in paper]
    claims.append(Claim(
        f"Theorem 2: once formed, every φ_i ≤ Φ + c = {limit:g}",
        all(p is not None and p <= limit for p in phimax),
        "max φ_i after forming " + ", ".join(_fmt(p) for p in phimax)))
    mind = [r["min_pairwise_distance"] for r in paper]
    claims.append(Claim(
        f"no two agents closer than r_safe = {sc.agent.potential.r_safe:g}",
        all(d > sc.agent.potential.r_safe for d in mind),
        "min pairwise distance " + ", ".join(_fmt(d) for d in mind)))
    return claims


def markdown(table: dict[str, list[dict[str, Any]]], claims: list[Claim], sc: Scenario,
             seeds: list[int]) -> str:
    """The table (mean over seeds, with the worst seed where it matters) and claims."""
    lines = [
        f"# Reproduction: scenario `{sc.name}`, {sc.n} agents, {sc.iterations} iterations, "
        f"seeds {seeds}",
        "",
        "Steady state = the last third of the run. Mean over seeds; `formed at` and "
        "`tracking at` list every seed.",
        "",
        "| method | " + " | ".join(COLUMNS.values()) + " |",
        "|---" * (len(COLUMNS) + 1) + "|",
    ]
    for m, rows in table.items():
        cells = []
        for key in COLUMNS:
            vals = [r[key] for r in rows]
            if key in ("formed_at", "tracking_at"):
                cells.append(" ".join(_fmt(v) for v in vals))
            elif key == "min_pairwise_distance":
                cells.append(_fmt(float(np.min(vals))))
            elif key == "max_error":
                cells.append(_fmt(float(np.max(vals))))
            elif key == "bound_violations":
                checked = all(r["bound_certified_fraction"] == 1.0 for r in rows)
                cells.append(_fmt(int(np.sum(vals))) + ("" if checked else " (uncertified)"))
            else:
                cells.append(_fmt(float(np.mean(vals))))
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    lines += ["", "## The paper's claims", ""]
    for c in claims:
        lines.append(f"- **{'holds' if c.holds else 'FAILS'}**: {c.text}. {c.detail}.")
    return "\n".join(lines) + "\n"


def reproduce(base: Scenario, out: Path, *, seeds: list[int] | None = None,
              methods: list[str] | None = None, iterations: int | None = None,
              jobs: int = 1) -> list[Claim]:
    """Run (``jobs`` worker processes, :func:`run_seeds`), draw, tabulate and check; write
    everything under ``out``.

    Returns:
        The checked claims.
    """
    seeds = list(range(5)) if seeds is None else seeds
    methods = list(sim.METHODS) if methods is None else methods
    for needed in ("paper", "no_formation"):
        if needed not in methods:
            methods.insert(0, needed)
    out.mkdir(parents=True, exist_ok=True)
    table, first, sc = run_seeds(base, seeds, methods, iterations, jobs)
    edges = sc.formation.edges()
    s0 = seeds[0]
    figures.trajectories(out / "fig1_trajectories_formation.png", first["paper"].x,
                         first["paper"].x_star, edges,
                         f"Agent trajectories, Φ = {sc.agent.phi_bound:g} (seed {s0})")
    figures.error_vs_bound(out / "fig2_error_formation.png", first["paper"].error,
                           first["paper"].bound,
                           f"Minimisation error with Φ = {sc.agent.phi_bound:g} (seed {s0})")
    figures.trajectories(out / "fig3_trajectories_no_formation.png",
                         first["no_formation"].x, first["no_formation"].x_star, edges,
                         f"Agent trajectories, no formation control (seed {s0})")
    figures.error_vs_bound(out / "fig4_error_no_formation.png", first["no_formation"].error,
                           first["no_formation"].bound,
                           f"Minimisation error, no formation control (seed {s0})")
    claims = check_claims(table, sc)
    (out / "table.md").write_text(markdown(table, claims, sc, seeds))
    summary = {
        "scenario": sc.name,
        "seeds": seeds,
        "iterations": sc.iterations,
        "runs": table,
        "claims": [{"claim": c.text, "holds": c.holds, "detail": c.detail} for c in claims],
    }
    (out / "summary.json").write_text(json.dumps(clean_json(summary), indent=2))
    return claims


def clean_json(v: Any) -> Any:
    """``v`` with numpy scalars made Python and non-finite floats made strings
    ("inf", "nan"), so that the file is strict JSON."""
    if isinstance(v, dict):
        return {str(k): clean_json(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [clean_json(x) for x in v]
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return v
