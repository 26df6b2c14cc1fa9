"""``zo-report BAG``: the paper-style figures, a table and ``summary.json`` from a bag alone.

Nothing is re-run: positions, readings, commands and telemetry come from the bag, and the
field (for f_k at the recorded positions, ∇f and η along the trajectory) from the scenario
the bag carries as an attachment. The launcher calls :func:`write_report` at the end of
every run.

Figures: ``trajectories.png`` (with formation edges and the minimiser's path),
``error.png`` (each agent's f_k(x_i) − f*_k against its recursive bound),
``potential.png`` (φ_i and Σφ), ``lambda_alpha.png`` (λ and the applied α),
``gradient_error.png`` (‖Λ − ∇f‖ against the certified δ), ``distance.png`` (minimum
pairwise distance against the safety distance).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from zo_field import figures, sim
from zo_field.bagdata import RunRecord, load_run, to_result
from zo_field.paper import clean_json
from zo_field.scenario import Scenario, ScenarioError
from zo_msgs_py import topics

FIGURES = ("trajectories.png", "error.png", "potential.png", "lambda_alpha.png",
           "gradient_error.png", "distance.png")


def _lines(path: Path, series: np.ndarray, title: str, ylabel: str, log: bool = False,
           extra: list[tuple[np.ndarray, str, str]] | None = None) -> None:
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    k = np.arange(series.shape[0])
    for i in range(series.shape[1]):
        ax.plot(k, series[:, i], lw=0.8, label=f"agent {i}" if series.shape[1] <= 10 else None)
    for values, style, label in extra or []:
        ax.plot(np.arange(values.shape[0]), values, style, lw=1.2, label=label)
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("iteration k")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=2, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(sc: Scenario, run: RunRecord, out: Path,
                 title: str | None = None) -> dict[str, Any]:
    """Write every figure, ``report.md`` and ``summary.json`` into ``out``; return the
    summary."""
    out.mkdir(parents=True, exist_ok=True)
    res = to_result(run, sc)
    title = title or sc.name
    figures.trajectories(out / "trajectories.png", res.x, res.x_star, sc.formation.edges(),
                         f"{title}: trajectories")
    figures.error_vs_bound(out / "error.png", res.error, res.bound,
                           f"{title}: each agent's error and its recursive bound")
    phi = np.where(np.isfinite(res.phi), res.phi, np.nan)
    _lines(out / "potential.png", np.maximum(phi, 1e-6), f"{title}: formation potential",
           "φ_i (Σφ black)", log=True,
           extra=[(np.maximum(np.nansum(phi, axis=1), 1e-6), "k-", "Σ φ_i"),
                  (np.full(phi.shape[0], sc.agent.phi_bound), "r--", "Φ")])
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7.0, 5.5), sharex=True)
    for i in range(sc.n):
        a1.plot(res.lam[:, i], lw=0.7)
        a2.plot(res.alpha_eff[:, i], lw=0.7)
    a1.set_ylabel("λ")
    a2.set_ylabel("α applied")
    a2.set_yscale("log")
    a2.set_xlabel("iteration k")
    a1.set_title(f"{title}: λ and α")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "lambda_alpha.png", dpi=110)
    plt.close(fig)
    gerr = np.linalg.norm(res.grad_est - res.grad_true, axis=2)
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    for i in range(sc.n):
        line, = ax.plot(np.maximum(gerr[:, i], 1e-9), lw=0.7)
        ax.plot(np.where(np.isfinite(res.delta[:, i]), res.delta[:, i], np.nan), "--", lw=0.7,
                color=line.get_color())
    ax.set_yscale("log")
    ax.set_xlabel("iteration k")
    ax.set_ylabel("‖Λ − ∇f‖ (dashed: certified δ)")
    ax.set_title(f"{title}: gradient estimate error and its bound")
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(out / "gradient_error.png", dpi=110)
    plt.close(fig)
    dmin = sim.pairwise_min_distance(res.x)
    _lines(out / "distance.png", dmin[:, None], f"{title}: closest pair of agents", "distance",
           extra=[(np.full(dmin.shape[0], sc.agent.potential.r_safe), "r--", "r_safe")])

    m = sim.metrics(res, sc)
    m["gradient_error_exceeds_delta"] = int(np.count_nonzero(
        np.isfinite(res.delta) & (gerr > res.delta * (1 + 1e-9) + 1e-9)))
    m["messages"] = run.counts
    m["events"] = [f"{n}: {msg}" for n, msg in run.events]
    m["refused"] = refusals(run, sc.n)
    (out / "summary.json").write_text(json.dumps(clean_json(m), indent=2))
    rows = [("iterations", m["iterations"]), ("steady mean f − f*", m["mean_error"]),
            ("steady max f − f*", m["max_error"]),
            ("steady mean ‖centroid − x*‖", m["mean_centroid_distance"]),
            ("min pairwise distance", m["min_pairwise_distance"]),
            ("steady mean Σφ", m["mean_potential"]), ("formed at", m["formed_at"]),
            ("tracking at", m["tracking_at"]), ("bound violations", m["bound_violations"]),
            ("‖Λ − ∇f‖ > δ", m["gradient_error_exceeds_delta"]),
            ("fault events recorded", len(run.events)),
            ("inputs refused by the agents", sum(m["refused"]["agents"].values())),
            ("poses refused by the field", m["refused"]["field"]),
            ("commands refused by the hub", m["refused"]["hub"]),
            ("bag messages left out as invalid", sum(m["refused"]["bag"].values()))]
    lines = [f"# Report: {title}", "", "| metric | value |", "|---|---|"]
    lines += [f"| {k} | {v:.4g} |" if isinstance(v, float) else f"| {k} | {v} |"
              for k, v in rows]
    lines += ["", "Figures: " + ", ".join(f"`{f}`" for f in FIGURES), ""]
    (out / "report.md").write_text("\n".join(lines))
    return m


def refusals(run: RunRecord, n: int) -> dict[str, Any]:
    """Messages refused as invalid (not finite, implausible, wrongly stamped or sized), by
    whom: each agent (its telemetry's last ``refused`` count), the field and the hub (their
    last count on /diagnostics, at most a second old), and this reading of the bag."""
    tel = run.telemetry.get("refused")
    agents = {str(i): int(np.nanmax(tel[:, i])) if tel is not None and tel.size
              and np.isfinite(tel[:, i]).any() else 0 for i in range(n)}
    return {"agents": agents,
            "field": run.reported_refusals.get("/" + topics.FIELD_NODE, 0),
            "hub": run.reported_refusals.get("/" + topics.HUB_NODE, 0),
            "bag": dict(sorted(run.refused.items()))}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="zo-report", description="Figures and metrics from a bag.")
    p.add_argument("bag", type=Path, help="bag folder recorded by zo-hub")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: BAG/../report)")
    args = p.parse_args(argv)
    try:
        sc, run = load_run(args.bag)
    except (ScenarioError, OSError) as exc:
        print(f"zo-report: {exc}", file=sys.stderr)
        return 2
    out = args.out or args.bag.resolve().parent / "report"
    m = write_report(sc, run, out)
    print((out / "report.md").read_text())
    print(f"zo-report: wrote {out} ({', '.join(FIGURES)}, report.md, summary.json)")
    return 0 if m["iterations"] > 0 else 1


if __name__ == "__main__":
    sys.exit(main())
