"""What a run means: the summary numbers of one simulated or recorded run.

``formed``, ``tracking``, the steady-state error, the certificates' violations and Prop. 1's
neighbourhoods, from a :class:`~zo_field.sim.simulator.SimResult` (the simulator's, or one
read back from a bag).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from zo_agent.core.certificates import neighbourhood_radius_sq
from zo_agent.core.estimator import EstimateStatus
from zo_field.sim.simulator import SimResult
from zo_field.world.scenario import Scenario

FloatArray = npt.NDArray[np.float64]


def prop1_neighbourhoods(result: SimResult, scenario: Scenario,
                         start: int) -> list[dict[str, Any]] | None:
    """Prop. 1's neighbourhood of each agent over the steady state (iterations ``start`` on).

    M_i = 2(η0 + η*)/(s²α) + δ̄²/s² (corrected constant,
    :func:`zo_agent.core.certificates.neighbourhood_radius_sq`) with the steady state's largest
    η0_k^i = |f_{k+1}(x_{k+1}^i) − f_k(x_{k+1}^i)|, largest η*_k, smallest applied α^i and
    largest δ̄^i (each the conservative end), against the largest ‖x_k^i − x*_k‖² there.

    Returns:
        Per agent ``{"agent", "M", "max_sq_distance", "inside"}`` (M = ∞ when a steady step
        was uncertified), or None for a field without a PL constant.
    """
    field = scenario.field
    s = field.pl_constant
    k_total = result.iterations
    if s is None or start >= k_total:
        return None
    ks = range(start, k_total)
    eta0 = np.abs(np.stack([field.value(result.x[k + 1], k + 1) - field.value(result.x[k + 1], k)
                            for k in ks]))
    eta_star = float(np.max(np.abs(np.diff(result.f_star[start:]))))
    sq = np.sum((result.x[start:] - result.x_star[start:, None, :]) ** 2, axis=2)
    out = []
    for i in range(result.x.shape[1]):
        alpha = float(np.min(result.alpha_eff[start:, i]))
        dbar = float(np.max(result.delta_bar[start:, i]))
        m = (neighbourhood_radius_sq(float(np.max(eta0[:, i])), eta_star, s, alpha, dbar)
             if alpha > 0 and np.isfinite(dbar) else math.inf)
        worst = float(np.max(sq[:, i]))
        out.append({"agent": i, "M": m, "max_sq_distance": worst, "inside": worst <= m})
    return out


def pairwise_min_distance(x: FloatArray) -> FloatArray:
    """Minimum distance between any two agents at each iteration: (K, n, d) → (K,)."""
    diff = x[:, :, None, :] - x[:, None, :, :]
    dist = np.linalg.norm(diff, axis=3)
    n = x.shape[1]
    dist[:, np.arange(n), np.arange(n)] = np.inf
    return np.asarray(dist.reshape(x.shape[0], -1).min(axis=1))


def first_stays(flags: npt.NDArray[np.bool_]) -> int | None:
    """First index from which ``flags`` holds to the end, None if it never settles."""
    if flags.size == 0 or not flags[-1]:
        return None
    bad = np.flatnonzero(~flags)
    return int(bad[-1] + 1) if bad.size else 0


def shape_offsets(scenario: Scenario) -> FloatArray:
    """Each agent's slot in the desired shape relative to the shape's centroid, (n, d)."""
    pos = np.asarray(scenario.formation.positions, dtype=np.float64)
    return np.asarray(pos - pos.mean(axis=0))


def shape_error(scenario: Scenario, x_star: FloatArray, f_star: FloatArray,
                ks: range) -> float:
    """The mean error f_k(x) − f*_k of the desired shape itself with its centroid on the
    minimiser, over the iterations ``ks``: what a group that holds its shape exactly and
    tracks perfectly would score (the yardstick of a formation's steady error)."""
    off = shape_offsets(scenario)
    field = scenario.field
    return float(np.mean([np.mean(field.value(x_star[k] + off, k)) - f_star[k] for k in ks]))


#: The smallest scale of the desired shape that still counts as formed (a group pressed
#: together by the pull of the gradient is formed; one collapsed to a point is not).
MIN_SCALE = 0.5


def in_shape(x: FloatArray, scenario: Scenario, tolerance: float | None = None
             ) -> npt.NDArray[np.bool_]:
    """Per iteration, whether the group holds the desired shape up to position and scale:
    every agent within ``tolerance`` (default: half the shortest desired neighbour
    distance) of its slot of the shape placed on the group's centroid and scaled to fit
    best (least squares), the scale at least :data:`MIN_SCALE`. Scale is allowed because
    the gradient's pull compresses a tracking group, uniformly to first order (the steady
    error of a compressed group is below its shape's); rotation is not, as the scenario
    fixes the orientation of the slots. (K + 1, n, d) → (K + 1,)."""
    if tolerance is None:
        tolerance = 0.5 * min_side(scenario)
    off = shape_offsets(scenario)
    rel = x - x.mean(axis=1, keepdims=True)
    scale = np.einsum("knd,nd->k", rel, off) / max(float(np.sum(off * off)), 1e-300)
    dev = rel - scale[:, None, None] * off[None]
    return np.asarray((np.max(np.linalg.norm(dev, axis=2), axis=1) <= tolerance)
                      & (scale >= MIN_SCALE))


def tracking_radius(scenario: Scenario) -> float:
    """How close the centroid must stay to the minimiser to count as tracking: the
    shortest desired neighbour distance, or half the shape's radius if that is larger
    (the minimiser in the inner half of a large formation)."""
    radius = float(np.max(np.linalg.norm(shape_offsets(scenario), axis=1)))
    return max(min_side(scenario), 0.5 * radius)


def min_side(scenario: Scenario) -> float:
    """The shortest desired distance between neighbours."""
    form = scenario.formation
    return float(min(np.min(np.linalg.norm(form.displacements(i), axis=1))
                     for i in range(form.n) if len(form.neighbours[i])))


def metrics(result: SimResult, scenario: Scenario, *, steady_fraction: float = 1.0 / 3.0,
            tracking_within: float | None = None) -> dict[str, Any]:
    """Summary numbers of one run (steady state = the last ``steady_fraction``).

    ``formed_at``: first iteration at which every agent has φ_i ≤ Φ (Theorem 2 then
    only promises φ_i ≤ Φ + c, so the group may later stretch while it tracks).
    ``in_shape_at``: first iteration from which, to the end, the group holds the desired
    shape up to position and scale (:func:`in_shape`): "formed" as a compressed but
    tracking group is.
    ``tracking_at``: first iteration from which ‖centroid − x*_k‖ ≤ ``tracking_within``
    (default :func:`tracking_radius`: the formation side, or half the shape's radius if
    larger) to the end.
    ``shape_error``: the steady error of the desired shape centred on the minimiser
    (:func:`shape_error`), and ``error_to_shape`` the run's steady mean error over it.
    ``bound_violations``: agent-iterations whose error exceeds its recursive bound.
    """
    k_total = result.iterations
    start = math.floor(k_total * (1.0 - steady_fraction))
    err = result.error[start:]
    centroid = result.x.mean(axis=1)
    cdist = np.linalg.norm(centroid - result.x_star, axis=1)
    min_pair = pairwise_min_distance(result.x)
    phi_bound = scenario.agent.phi_bound
    formed_flags = np.all(result.phi <= phi_bound, axis=1)
    formed = int(np.argmax(formed_flags)) if np.any(formed_flags) else None
    radius = tracking_radius(scenario) if tracking_within is None else tracking_within
    yardstick = shape_error(scenario, result.x_star, result.f_star, range(start, k_total))
    tracking = first_stays(cdist <= radius)
    finite_bound = np.isfinite(result.bound)
    tol = 1e-9 * (1.0 + np.abs(result.bound))
    violations = int(np.count_nonzero(finite_bound & (result.error > result.bound + tol)))
    return {
        "method": result.method,
        "iterations": k_total,
        "mean_error": float(np.mean(err)),
        "max_error": float(np.max(err)),
        "mean_centroid_distance": float(np.mean(cdist[start:])),
        "max_centroid_distance": float(np.max(cdist[start:])),
        "min_pairwise_distance": float(np.min(min_pair)),
        "mean_potential": float(np.mean(np.sum(result.phi[start:], axis=1))),
        "formed_at": formed,
        "max_potential_after_formed": (
            float(np.max(result.phi[formed:])) if formed is not None else None
        ),
        "in_shape_at": first_stays(in_shape(result.x, scenario)),
        "tracking_at": tracking,
        "shape_error": yardstick,
        "error_to_shape": float(np.mean(err)) / yardstick if yardstick > 0 else math.inf,
        "bound_checked": bool(np.any(finite_bound)),
        "bound_violations": violations,
        "bound_certified_fraction": float(np.mean(finite_bound[1:])),
        "prop1": prop1_neighbourhoods(result, scenario, start),
        "degenerate_steps": int(np.count_nonzero(result.status != EstimateStatus.OK)),
    }
