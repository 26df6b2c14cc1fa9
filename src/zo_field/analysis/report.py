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
import base64
import html
import json
import sys
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from zo_field import sim
from zo_field.analysis import figures
from zo_field.analysis.paper import clean_json
from zo_field.analysis.timing import realtime_timing, timing_lines
from zo_field.bag.provenance import tool_provenance
from zo_field.bag.reader import RunRecord, load_run, to_result
from zo_field.bag.recorder import read_metadata
from zo_field.world.scenario import Scenario, ScenarioError
from zo_msgs_py import topics

FIGURES = ("trajectories.png", "error.png", "potential.png", "lambda_alpha.png",
           "gradient_error.png", "distance.png")


def _lines(path: Path, series: np.ndarray, title: str, ylabel: str, log: bool = False,
           extra: list[tuple[np.ndarray, str, str]] | None = None,
           labels: list[str] | None = None) -> None:
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    k = np.arange(series.shape[0])
    for i in range(series.shape[1]):
        label = labels[i] if labels else (f"agent {i}" if series.shape[1] <= 10 else None)
        ax.plot(k, series[:, i], lw=0.8, label=label)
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


def write_report(sc: Scenario, run: RunRecord, out: Path, title: str | None = None,
                 bag: Path | None = None) -> dict[str, Any]:
    """Write every figure, ``report.md``, ``report.html`` and ``summary.json`` into
    ``out``; return the summary. ``bag``: where the run's provenance is read from."""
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
    figures.lambda_alpha(out / "lambda_alpha.png", res.lam, res.alpha_eff, sc.dt, title)
    gerr = np.linalg.norm(res.grad_est - res.grad_true, axis=2)
    figures.gradient_error(out / "gradient_error.png", gerr, res.delta, sc.dt, title)
    dmin = sim.pairwise_min_distance(res.x)
    _lines(out / "distance.png", dmin[:, None], f"{title}: closest pair of agents",
           "distance (world units)", labels=["closest pair (min over i ≠ j of ‖x_i − x_j‖)"],
           extra=[(np.full(dmin.shape[0], sc.agent.potential.r_safe), "r--", "r_safe")])

    m = _summary(sc, run, res, gerr, bag)
    (out / "summary.json").write_text(json.dumps(clean_json(m), indent=2))
    rows = _rows(m, len(run.events))
    lines = [f"# Report: {title}", "", "| metric | value | what it is |", "|---|---|---|"]
    lines += [f"| {k} | {_fmt(v)} | {DEFINITIONS[k]} |" for k, v in rows]
    if "realtime" in m:
        lines += ["", *timing_lines(m["realtime"])]
    lines += ["", "## Figures", ""]
    lines += [f"- `{f}`: {FIGURE_CAPTIONS[f]}" for f in FIGURES]
    lines += ["", "## Provenance", "", "| | |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in _provenance_rows(m["provenance"])]
    lines.append("")
    (out / "report.md").write_text("\n".join(lines))
    write_html(out, title, rows, m["provenance"])
    return m


def _summary(sc: Scenario, run: RunRecord, res: sim.SimResult, gerr: np.ndarray,
             bag: Path | None) -> dict[str, Any]:
    """summary.json: the run's metrics, what the bag says beyond them, and provenance."""
    m = sim.metrics(res, sc)
    m["gradient_error_exceeds_delta"] = int(np.count_nonzero(
        np.isfinite(res.delta) & (gerr > res.delta * (1 + 1e-9) + 1e-9)))
    m["messages"] = run.counts
    m["events"] = [f"{n}: {msg}" for n, msg in run.events]
    m["refused"] = refusals(run, sc.n)
    if sc.is_realtime_run:
        m["realtime"] = realtime_timing(sc, run)
    m["provenance"] = {"run": run_provenance_of(bag), "report": tool_provenance(),
                       "seed": sc.seed, "scenario": sc.name}
    return m


#: One line of definition per metric of report.md (the steady state is the last third).
DEFINITIONS: dict[str, str] = {
    "iterations": "iterations K with commands in the bag",
    "steady mean f − f*": "mean over agents and the last third of iterations of "
                          "f_k(x_k^i) − f*_k",
    "steady max f − f*": "largest f_k(x_k^i) − f*_k over agents and the last third",
    "steady mean ‖centroid − x*‖": "mean distance of the agents' centroid from the minimiser "
                                   "x*_k over the last third",
    "min pairwise distance": "smallest ‖x_k^i − x_k^j‖, i ≠ j, over the whole run (the "
                             "safety distance is r_safe)",
    "steady mean Σφ": "mean over the last third of the summed formation potentials Σ_i φ_i",
    "formed at": "first iteration at which every agent has φ_i ≤ Φ (none: never)",
    "tracking at": "first iteration from which the centroid stays within one formation side "
                   "of x*_k to the end (none: never)",
    "bound violations": "agent-iterations whose f_k(x_k^i) − f*_k exceeds its recursive "
                        "bound, eq. (recursive), where that bound is finite",
    "certified fraction": "fraction of agent-iterations whose recursive bound is finite "
                          "(after an uncertified step it restarts from the error)",
    "agents inside Prop. 1's neighbourhood": "agents whose largest steady ‖x_k^i − x*_k‖² is "
                                             "within M_i = 2(η0 + η*)/(s²α) + δ̄²/s² of the "
                                             "steady state (per agent in summary.json)",
    "‖Λ − ∇f‖ > δ": "agent-iterations whose gradient estimate error exceeds its certified δ",
    "fault events recorded": "WARN or ERROR statuses on /diagnostics in the bag",
    "inputs refused by the agents": "invalid poses, readings and range readings refused by "
                                    "the agents (telemetry refused, summed)",
    "poses refused by the field": "invalid poses refused by the field (its last count on "
                                  "/diagnostics)",
    "commands refused by the hub": "invalid commands refused by the hub (its last count on "
                                   "/diagnostics)",
    "bag messages left out as invalid": "messages of the bag that their receivers would "
                                        "refuse, left out of this report",
}

FIGURE_CAPTIONS = {
    "trajectories.png": "agent paths, final formation and the minimiser's path x*_k",
    "error.png": "each agent's f_k(x_k^i) − f*_k (solid) against its recursive bound (dashed)",
    "potential.png": "each agent's φ_i, their sum and Φ",
    "lambda_alpha.png": "each agent's weight λ and applied step α",
    "gradient_error.png": "each agent's ‖Λ − ∇f‖ (solid) against its certified δ (dashed)",
    "distance.png": "distance of the closest pair of agents against r_safe",
}


def _rows(m: dict[str, Any], events: int) -> list[tuple[str, Any]]:
    ref = m["refused"]
    return [("iterations", m["iterations"]), ("steady mean f − f*", m["mean_error"]),
            ("steady max f − f*", m["max_error"]),
            ("steady mean ‖centroid − x*‖", m["mean_centroid_distance"]),
            ("min pairwise distance", m["min_pairwise_distance"]),
            ("steady mean Σφ", m["mean_potential"]), ("formed at", m["formed_at"]),
            ("tracking at", m["tracking_at"]), ("bound violations", m["bound_violations"]),
            ("certified fraction", m["bound_certified_fraction"]),
            ("agents inside Prop. 1's neighbourhood", _prop1(m.get("prop1"))),
            ("‖Λ − ∇f‖ > δ", m["gradient_error_exceeds_delta"]),
            ("fault events recorded", events),
            ("inputs refused by the agents", sum(ref["agents"].values())),
            ("poses refused by the field", ref["field"]),
            ("commands refused by the hub", ref["hub"]),
            ("bag messages left out as invalid", sum(ref["bag"].values()))]


def _prop1(rows: list[dict[str, Any]] | None) -> str:
    if not rows:
        return "not evaluated (no PL constant)"
    inside = [r["agent"] for r in rows if r["inside"]]
    return f"{len(inside)} of {len(rows)}"


def _fmt(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else ("none" if v is None else str(v))


def run_provenance_of(bag: Path | None) -> dict[str, str]:
    """The provenance the hub stored in the bag's metadata (empty for other bags)."""
    if bag is None:
        return {}
    custom = read_metadata(Path(bag)).get("custom_data") or {}
    return {k.removeprefix("provenance."): str(v) for k, v in custom.items()
            if str(k).startswith("provenance.")}


def _provenance_rows(prov: dict[str, Any]) -> list[tuple[str, str]]:
    rows = [("scenario, seed", f"{prov['scenario']}, {prov['seed']}")]
    rows += [(f"run: {k}", v) for k, v in sorted(prov["run"].items())]
    rows += [(f"report: {k}", v) for k, v in sorted(prov["report"].items())]
    return rows


def write_html(out: Path, title: str, rows: list[tuple[str, Any]],
               prov: dict[str, Any]) -> Path:
    """``report.html``: the table, the definitions, the figures embedded, the provenance."""
    def row(cells: list[str]) -> str:
        return "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>"

    figures_html = []
    for name in FIGURES:
        path = out / name
        if path.exists():
            data = base64.b64encode(path.read_bytes()).decode()
            figures_html.append(f"<figure><img alt='{name}' src='data:image/png;base64,{data}'>"
                                f"<figcaption>{html.escape(name)}: "
                                f"{html.escape(FIGURE_CAPTIONS[name])}</figcaption></figure>")
    body = "\n".join([
        f"<h1>Report: {html.escape(title)}</h1>",
        "<table><tr><th>metric</th><th>value</th><th>what it is</th></tr>",
        *(row([k, _fmt(v), DEFINITIONS[k]]) for k, v in rows), "</table>",
        "<h2>Figures</h2>", *figures_html,
        "<h2>Provenance</h2><table>", *(row([k, v]) for k, v in _provenance_rows(prov)),
        "</table>"])
    page = ("<!DOCTYPE html><html><head><meta charset='utf-8'>"
            f"<title>{html.escape(title)}</title><style>body{{font-family:sans-serif;"
            "max-width:60em;margin:auto}td,th{border:1px solid #ccc;padding:2px 6px}"
            "table{border-collapse:collapse}img{max-width:100%}</style></head><body>"
            f"{body}</body></html>")
    path = out / "report.html"
    path.write_text(page)
    return path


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
    m = write_report(sc, run, out, bag=args.bag)
    print((out / "report.md").read_text())
    print(f"zo-report: wrote {out} ({', '.join(FIGURES)}, report.md, summary.json)")
    return 0 if m["iterations"] > 0 else 1


if __name__ == "__main__":
    sys.exit(main())
