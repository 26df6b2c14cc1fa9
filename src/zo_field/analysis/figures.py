"""Paper-style figures from a run's arrays (matplotlib, Agg backend, PNG files).

The functions take plain arrays, so the simulator's :class:`~zo_field.sim.SimResult`
and, later, a recorded bag can both be drawn by the same code.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def _save(fig: Any, path: Path, dpi: int) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def trajectories(path: Path, x: FloatArray, x_star: FloatArray, edges: list[tuple[int, int]],
                 title: str) -> Path:
    """Agent paths (first two axes), final positions (dots) with formation edges, and the
    minimiser's path with its final position (star). ``x``: (K + 1, n, d)."""
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    n = x.shape[1]
    colours = plt.cm.tab10(np.arange(n) % 10)
    # Agents thin and faint below; the minimiser's path on top, so that laps of the
    # agents over it never hide it.
    for i in range(n):
        ax.plot(x[:, i, 0], x[:, i, 1], lw=0.6, color=colours[i], alpha=0.45,
                label="agent paths" if i == 0 else None)
    last = x[-1]
    for e, (i, j) in enumerate(edges):
        ax.plot([last[i, 0], last[j, 0]], [last[i, 1], last[j, 1]], color="0.2", lw=1.0,
                zorder=3, label="formation edges (final)" if e == 0 else None)
    ax.scatter(last[:, 0], last[:, 1], c=colours, s=30, zorder=4, label="agents (final)")
    ax.scatter(x[0, :, 0], x[0, :, 1], c=colours, s=14, marker="x", zorder=4,
               label="agents (start)")
    ax.plot(x_star[:, 0], x_star[:, 1], color="white", lw=3.2, zorder=5)
    ax.plot(x_star[:, 0], x_star[:, 1], color="crimson", lw=1.6, ls="--", zorder=6,
            label="minimiser path x*_k")
    ax.scatter([x_star[-1, 0]], [x_star[-1, 1]], marker="*", s=220, c="gold",
               edgecolors="k", zorder=7, label="minimiser (final)")
    ax.set_aspect("equal")
    ax.set_xlabel("x₁ (world units)")
    ax.set_ylabel("x₂ (world units)")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path, 120)


def error_vs_bound(path: Path, error: FloatArray, bound: FloatArray, title: str) -> Path:
    """Each agent's f_k(x_k^i) − f*_k (solid) against its recursive bound (dashed), log
    scale. ``error``, ``bound``: (K + 1, n)."""
    fig, ax = plt.subplots(figsize=(7.0, 4.5))
    n = error.shape[1]
    colours = plt.cm.tab10(np.arange(n) % 10)
    k = np.arange(error.shape[0])
    floor = 1e-6
    for i in range(n):
        ax.plot(k, np.maximum(error[:, i], floor), color=colours[i], lw=0.8,
                label=f"agent {i}" if n <= 10 else None)
        if np.any(np.isfinite(bound[:, i])):
            ax.plot(k, np.maximum(bound[:, i], floor), color=colours[i], lw=0.8, ls="--")
    ax.set_yscale("log")
    ax.set_xlabel("iteration k")
    ax.set_ylabel("f_k(x_k^i) − f*_k   (dashed: recursive bound)")
    ax.set_title(title)
    if n <= 10:
        ax.legend(loc="upper right", fontsize=7, ncol=2)
    ax.grid(alpha=0.3, which="both")
    return _save(fig, path, 120)


def lambda_alpha(path: Path, lam: FloatArray, alpha_eff: FloatArray, dt: float,
                 title: str) -> Path:
    """Each agent's λ_k (top) and applied α (bottom, log scale); (K, n) each."""
    n = lam.shape[1]
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7.0, 5.5), sharex=True)
    for i in range(n):
        label = f"agent {i}" if n <= 10 else None
        a1.plot(lam[:, i], lw=0.7, label=label)
        a2.plot(alpha_eff[:, i], lw=0.7, label=label)
    a1.set_ylabel("λ_k^i (weight of Λ)")
    a2.set_ylabel("α applied (after the step cap)")
    a2.set_yscale("log")
    a2.set_xlabel(f"iteration k (dt = {dt:g} s)")
    a1.set_title(f"{title}: λ and α")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    if n <= 10:
        a1.legend(fontsize=7, ncol=4, loc="best")
    return _save(fig, path, 110)


def gradient_error(path: Path, gerr: FloatArray, delta: FloatArray, dt: float,
                   title: str) -> Path:
    """Each agent's ‖Λ − ∇f_k‖ (solid) against its certified δ_k (dashed); (K, n) each."""
    n = gerr.shape[1]
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    for i in range(n):
        line, = ax.plot(np.maximum(gerr[:, i], 1e-9), lw=0.7,
                        label=f"agent {i}" if n <= 10 else None)
        ax.plot(np.where(np.isfinite(delta[:, i]), delta[:, i], np.nan), "--", lw=0.7,
                color=line.get_color())
    ax.plot([], [], "k-", lw=0.7, label="‖Λ − ∇f‖ (solid)")
    ax.plot([], [], "k--", lw=0.7, label="certified δ (dashed)")
    ax.legend(fontsize=7, ncol=3, loc="best")
    ax.set_yscale("log")
    ax.set_xlabel(f"iteration k (dt = {dt:g} s)")
    ax.set_ylabel("gradient error ‖Λ − ∇f_k(x_i)‖")
    ax.set_title(f"{title}: gradient estimate error and its bound")
    ax.grid(alpha=0.3, which="both")
    return _save(fig, path, 110)
