#!/usr/bin/env python3
"""The figure of docs/robustness.md's sensor section, from two zo-sweep folders.

    python scripts/sensor_figure.py [--noise runs/robustness/noise]
        [--dropout runs/robustness/dropout] [--out runs/robustness/sensors.png]

Median steady error f − f* of the paper's method and of no formation control against the
noise σ (left) and the dropout rate (right), with the seeds' range as a band.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np


def _series(folder: Path, key: str) -> dict[str, tuple[list[float], list[list[float]]]]:
    """method → (values of ``key``, per value the seeds' steady mean errors)."""
    out: dict[str, dict[float, list[float]]] = {}
    for f in (folder / "runs").glob("*.json"):
        r = json.loads(f.read_text())
        value = next(float(s.split("=", 1)[1]) for s in r["settings"] if s.startswith(key))
        out.setdefault(r["method"], {}).setdefault(value, []).append(r["mean_error"])
    return {m: (sorted(v), [v[x] for x in sorted(v)]) for m, v in out.items()}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--noise", type=Path, default=Path("runs/robustness/noise"))
    p.add_argument("--dropout", type=Path, default=Path("runs/robustness/dropout"))
    p.add_argument("--out", type=Path, default=Path("runs/robustness/sensors.png"))
    args = p.parse_args(argv)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, folder, key, label in ((axes[0], args.noise, "sensors.noise", "noise σ"),
                                   (axes[1], args.dropout, "sensors.dropout", "dropout rate")):
        for method, (xs, errs) in sorted(_series(folder, key).items()):
            med = [float(np.median(e)) for e in errs]
            ax.plot(xs, med, "o-", label=method)
            ax.fill_between(xs, [min(e) for e in errs], [max(e) for e in errs], alpha=0.2)
        ax.set_xlabel(label)
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    axes[0].set_ylabel("steady mean f − f* (median, range over seeds)")
    axes[0].legend()
    fig.suptitle("Tracking against sensor noise and lost readings (default scenario)")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"sensor_figure: wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
