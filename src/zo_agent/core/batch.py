"""Every agent's step of one iteration at once: :func:`~zo_agent.core.step.agent_step`
vectorised over the agents.

The same equations as the per-agent step with its default estimator Λ: eq.
(gradientEstimate) with the same robust filter and eigen-cut (:mod:`.estimator`), φ and ∇φ
of the chosen barrier (:mod:`.formation`), λ, α, the step cap, u = −α p, the slab
certificate δ and δ̄. The agents' neighbour lists are padded to the largest degree (a mask
marks the real slots) and the range sensor is the full distance matrix, so one iteration is
a few dozen array operations whatever n is.

It equals the per-agent step up to rounding (sums and solves in another order; tested to
1e-12 on random groups). The nodes, the bit-exact engine of the simulator and ``zo-verify``
keep calling :func:`~zo_agent.core.step.agent_step`; this is the engine of sweeps.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from zo_agent.core.estimator import FEASIBILITY_RTOL, EstimateStatus, sign_patterns, vertices
from zo_agent.core.formation import COINCIDENT, MAX_LOG, SIGMAS, TINY, PotentialParams
from zo_agent.core.step import AgentParams

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.intp]


@dataclass(frozen=True)
class Graph:
    """The formation graph padded to the largest degree M.

    Attributes:
        neighbours: (n, M) neighbour indices, in each agent's own order (0 in padding).
        mask: (n, M) which slots are neighbours.
        c: (n, M, d) desired displacements c_ij (0 in padding).
    """

    neighbours: IntArray
    mask: BoolArray
    c: FloatArray

    @functools.cached_property
    def subsets(self) -> tuple[IntArray, IntArray]:
        """Every (agent, d-subset of its neighbour slots): the agents (P,), ascending, and
        the flat indices agent·M + slot of the subsets' slots (P, d)."""
        width = self.mask.shape[1]
        d = self.c.shape[2]
        sub = _subsets(width, d)
        agent, which = np.nonzero(np.all(self.mask[:, sub], axis=2))
        return agent, agent[:, None] * width + sub[which]

    @classmethod
    def of(cls, neighbours: Sequence[Sequence[int]], displacements: Sequence[npt.ArrayLike],
           d: int) -> Graph:
        """From per-agent neighbour lists and their (m_i, d) desired displacements."""
        n = len(neighbours)
        width = max((len(nb) for nb in neighbours), default=0)
        idx = np.zeros((n, width), dtype=np.intp)
        mask = np.zeros((n, width), dtype=bool)
        c = np.zeros((n, width, d))
        for i, nb in enumerate(neighbours):
            idx[i, :len(nb)] = nb
            mask[i, :len(nb)] = True
            c[i, :len(nb)] = np.asarray(displacements[i], dtype=np.float64).reshape(-1, d)
        return cls(idx, mask, c)


@dataclass(frozen=True)
class BatchResult:
    """:class:`~zo_agent.core.step.StepResult` of every agent, stacked along axis 0."""

    u: FloatArray
    grad_est: FloatArray
    grad_phi: FloatArray
    p: FloatArray
    lam: FloatArray
    alpha: FloatArray
    alpha_eff: FloatArray
    phi: FloatArray
    delta: FloatArray
    delta_bar: FloatArray
    status: IntArray
    n_used: IntArray


def batch_step(x: FloatArray, y: FloatArray, graph: Graph, params: AgentParams, *,
               certify: bool = True) -> BatchResult:
    """Every agent's step at positions x (n, d) and readings y (n,): what
    :func:`~zo_agent.core.step.agent_step` gives each agent i with its neighbours' poses
    and readings and its range sensor (every other agent within ``sensing_radius``)."""
    with np.errstate(over="ignore", invalid="ignore", under="ignore", divide="ignore"):
        return _batch_step(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64),
                           graph, params, certify)


def _batch_step(x: FloatArray, y: FloatArray, graph: Graph, params: AgentParams,
                certify: bool) -> BatchResult:
    n = x.shape[0]
    self_ok = np.all(np.isfinite(x), axis=1)
    grad_est, status, used, v, q, dist_nb = _estimate(x, y, graph, params)
    ok = status == EstimateStatus.OK
    rel = x[None, :, :] - x[:, None, :]  # rel[i, k] = x_k − x_i, the range reading
    dist = np.linalg.norm(rel, axis=2)
    sensed = (dist <= params.sensing_radius) & ~np.eye(n, dtype=bool)
    sensed &= np.all(np.isfinite(rel), axis=2)
    phi, grad_phi, nearest = _potential(x, graph, rel, dist, sensed, params.potential)
    if params.formation:
        lam = _weight(grad_est, grad_phi, phi, ok, params)
    else:
        lam = np.where(ok, 1.0, 0.0)
    alpha = _step_size(grad_est, grad_phi, phi, ok, params)
    lam = np.where(nearest <= params.potential.r_safe, 0.0, lam)
    p = lam[:, None] * grad_est + (1.0 - lam)[:, None] * grad_phi
    norm_p = _scaled_norm(p)
    cap = _cap(dist, sensed, params)
    alpha_eff = np.where((norm_p > 0.0) & (alpha * norm_p > cap), cap / norm_p, alpha)
    u = -alpha_eff[:, None] * p
    delta = np.full(n, math.inf)
    if certify:
        a = 0.5 * params.lipschitz * dist_nb
        delta = np.where(ok, _slab(v, q, a, used, grad_est, graph), math.inf)
    delta = np.where(delta >= 0.0, delta, math.inf)  # NaN from absurd readings: not certified
    dbar = delta + (1.0 - lam) * np.linalg.norm(grad_est - grad_phi, axis=1)
    dbar = np.where(dbar >= 0.0, dbar, math.inf)
    n_used = np.count_nonzero(used, axis=1)
    # Without a position nothing is defined: hold still (as agent_step does).
    zero = ~self_ok
    for arr in (u, grad_est, grad_phi, p):
        arr[zero] = 0.0
    for arr, hold in ((lam, 0.0), (alpha, 0.0), (alpha_eff, 0.0), (phi, math.inf),
                      (delta, math.inf), (dbar, math.inf)):
        arr[zero] = hold
    status = np.where(zero, int(EstimateStatus.INVALID_SELF), status)
    n_used = np.where(zero, 0, n_used)
    return BatchResult(u, grad_est, grad_phi, p, lam, alpha, alpha_eff, phi, delta, dbar,
                       status, n_used)


def _estimate(x: FloatArray, y: FloatArray, graph: Graph,
              params: AgentParams) -> tuple[FloatArray, IntArray, BoolArray, FloatArray,
                                            FloatArray, FloatArray]:
    """Λ of every agent (:func:`~zo_agent.core.estimator.estimate_gradient`); also the
    used-neighbour mask, the unit directions v, the quotients q and the distances."""
    d = x.shape[1]
    xn = x[graph.neighbours]  # (n, M, d)
    yn = y[graph.neighbours]
    self_ok = np.all(np.isfinite(x), axis=1) & np.isfinite(y)
    finite = graph.mask & np.all(np.isfinite(xn), axis=2) & np.isfinite(yn)
    diff = np.where(finite[:, :, None], xn - x[:, None, :], 0.0)
    dist = np.linalg.norm(diff, axis=2)
    used = finite & (dist > params.min_distance) & np.isfinite(dist) & self_ok[:, None]
    safe = np.where(used, dist, 1.0)
    v = np.where(used[:, :, None], diff / safe[:, :, None], 0.0)
    vt = np.swapaxes(v, 1, 2)  # (n, d, M); matmul, not einsum: several times faster here
    normal = vt @ v
    w, vecs = np.linalg.eigh(normal)
    trusted = w >= w[:, -1:] / params.cond_limit
    rank = np.count_nonzero(trusted, axis=1)
    q = np.where(used, (yn - y[:, None]) / safe, 0.0)
    b = vt @ q[:, :, None]  # (n, d, 1)
    t = (np.swapaxes(vecs, 1, 2) @ b)[:, :, 0] / np.where(w != 0.0, w, 1.0)
    grad = (vecs @ t[:, :, None])[:, :, 0]
    enough = (np.count_nonzero(used, axis=1) >= d) & (rank >= d)
    good = self_ok & enough & np.all(np.isfinite(grad), axis=1)
    status = np.where(good, int(EstimateStatus.OK), int(EstimateStatus.DEGENERATE))
    status = np.where(self_ok, status, int(EstimateStatus.INVALID_SELF))
    used = np.where(self_ok[:, None], used, False)
    return np.where(good[:, None], grad, 0.0), status, used, v, q, dist


def _per_agent(n: int, agent: IntArray, values: FloatArray) -> FloatArray:
    """Σ over each agent's pairs of ``values`` ((P,) or (P, d)), in pair order."""
    if values.ndim == 1:
        return np.bincount(agent, weights=values, minlength=n).astype(np.float64)
    return np.stack([np.bincount(agent, weights=values[:, j], minlength=n)
                     for j in range(values.shape[1])], axis=1)


def _potential(x: FloatArray, graph: Graph, rel: FloatArray, dist: FloatArray,
               sensed: BoolArray, pp: PotentialParams) -> tuple[FloatArray, FloatArray,
                                                                 FloatArray]:
    """φ, ∇φ and the nearest sensed distance of every agent
    (:func:`~zo_agent.core.formation.formation_potential`). The barrier is computed over
    the sensed pairs only (about a tenth of the distance matrix in a formed lattice)."""
    n = x.shape[0]
    xn = x[graph.neighbours]
    heard = graph.mask & np.all(np.isfinite(xn), axis=2) & np.all(np.isfinite(graph.c), axis=2)
    err = np.where(heard[:, :, None], x[:, None, :] - xn - graph.c, 0.0)
    gamma = np.sum(err * err, axis=(1, 2))
    grad_gamma = 2.0 * np.sum(err, axis=1)
    nearest = np.min(np.where(sensed, dist, math.inf), axis=1)
    agent, other = np.nonzero(sensed)  # pairs in agent order, then the other's index
    rel_p, dist_p = rel[agent, other], dist[agent, other]
    inside = dist_p <= pp.r_safe
    any_inside = np.bincount(agent[inside], minlength=n) > 0
    escape = _escape(n, agent, rel_p, dist_p, inside, grad_gamma, pp)
    t = np.clip((dist_p - pp.r_safe) / pp.margin, 0.0, 1.0)
    b, db = t * t * (3.0 - 2.0 * t), 6.0 * t * (1.0 - t) / pp.margin
    active = db > 0.0
    agent, b, db = agent[active], b[active], db[active]
    unit_away = -rel_p[active] / np.maximum(dist_p[active], 1e-300)[:, None]
    log_beta = _per_agent(n, agent, np.log(b))
    beta = np.exp(log_beta)
    if pp.kind == "exponential":
        dlog_beta = _per_agent(n, agent, (db / b)[:, None] * unit_away)
        scale = np.exp(-beta)
        grad = np.where(any_inside[:, None], escape,
                        scale[:, None] * (grad_gamma - (gamma * beta)[:, None] * dlog_beta))
        return gamma * scale, grad, nearest
    rho = pp.offset
    if pp.kind == "additive":
        value = gamma + rho * _per_agent(n, agent, 1.0 / b - 1.0)
        grad = grad_gamma - rho * _per_agent(n, agent, (db / (b * b))[:, None] * unit_away)
        fine = np.isfinite(value) & np.all(np.isfinite(grad), axis=1)
        fallback = grad
    else:  # the ratio barrier (γ + ρ)/β − ρ
        dlog_beta = _per_agent(n, agent, (db / b)[:, None] * unit_away)
        pull = np.where(dlog_beta == 0.0, 0.0, (gamma + rho)[:, None] * dlog_beta)
        grad_dir = grad_gamma - pull
        inv_beta = np.exp(-log_beta)
        value = (gamma + rho) * inv_beta - rho
        grad = inv_beta[:, None] * grad_dir
        fine = ((-log_beta < MAX_LOG) & np.isfinite(gamma) & np.isfinite(value)
                & np.all(np.isfinite(grad), axis=1))
        fallback = grad_dir
    # Beyond floating point: φ = ∞ and ∇φ of unit length in its own direction.
    phi = np.where(fine, np.maximum(value, 0.0), math.inf)
    grad = np.where(fine[:, None], grad, _unit(fallback))
    phi = np.where(any_inside, math.inf, phi)
    grad = np.where(any_inside[:, None], escape, grad)
    return phi, grad, nearest


def _escape(n: int, agent: IntArray, rel: FloatArray, dist: FloatArray, inside: BoolArray,
            grad_gamma: FloatArray, pp: PotentialParams) -> FloatArray:
    """∇φ inside r_safe (``formation._escape``), from the sensed pairs: unit vectors towards
    the violators, each agent's own ∇γ for coincident ones, e_1 when they cancel (rows
    without a violator: whatever; the caller uses only the others)."""
    if not np.any(inside):
        return np.zeros_like(grad_gamma)
    towards = rel[inside] / np.maximum(dist[inside], 1e-300)[:, None]
    grad = _per_agent(n, agent[inside], towards)
    coincident = np.bincount(agent[inside & (dist <= COINCIDENT * pp.r_safe)], minlength=n)
    tie = _unit(grad_gamma)
    tie[~np.any(tie != 0.0, axis=1), 0] = 1.0
    grad = np.where(coincident[:, None] > 0, grad + coincident[:, None] * tie, grad)
    still = ~np.any(grad != 0.0, axis=1)
    grad[still] = 0.0
    grad[still, 0] = 1.0
    return np.asarray(grad)


def _unit(v: FloatArray) -> FloatArray:
    """Row-wise ``formation.unit_vector``: v/‖v‖ without overflow; 0 stays 0."""
    v = np.where(np.isinf(v), np.sign(v), v) if np.any(np.isinf(v)) else v
    v = np.nan_to_num(v, nan=0.0)
    big = np.max(np.abs(v), axis=1)
    w = v / np.where(big > 0.0, big, 1.0)[:, None]
    norm = np.linalg.norm(w, axis=1)
    return np.where(big[:, None] > 0.0, w / np.where(norm > 0.0, norm, 1.0)[:, None], 0.0)


def _scaled_norm(v: FloatArray) -> FloatArray:
    """Row-wise ``formation.scaled_norm``."""
    big = np.max(np.abs(v), axis=1)
    plain = (big == 0.0) | ~np.isfinite(big)
    scaled = big * np.linalg.norm(v / np.where(plain, 1.0, big)[:, None], axis=1)
    return np.where(plain, big, scaled)


def _weight(grad_est: FloatArray, grad_phi: FloatArray, phi: FloatArray, ok: BoolArray,
            params: AgentParams) -> FloatArray:
    """λ of every agent (``formation.formation_weight``)."""
    sigma = SIGMAS[params.sigma]
    sig_phi = sigma(phi)  # type: ignore[arg-type]
    if params.weight == "potential":
        lam = np.where(sig_phi <= 0.0, params.lambda0, np.minimum(
            params.lambda0, sigma(params.phi_bound) / np.where(sig_phi > 0.0, sig_phi, 1.0)))
        return np.where(ok & np.isfinite(phi), lam, 0.0)
    gap = _scaled_norm(grad_est - grad_phi)
    ratio = _scaled_norm(grad_phi) / np.where(gap > 0.0, gap, 1.0) * (
        sigma(params.phi_bound) / np.where(sig_phi > 0.0, sig_phi, 1.0))
    lam = np.where((sig_phi <= 0.0) | (gap <= 0.0) | ~np.isfinite(ratio), params.lambda0,
                   np.minimum(params.lambda0, np.maximum(ratio, 0.0)))
    return np.where(ok & np.isfinite(phi), lam, 0.0)


def _step_size(grad_est: FloatArray, grad_phi: FloatArray, phi: FloatArray, ok: BoolArray,
               params: AgentParams) -> FloatArray:
    """α of every agent (``formation.step_size``)."""
    alpha0 = min(1.0 / params.lipschitz_phi, 1.0 / params.lipschitz)
    gap = _scaled_norm(grad_est - grad_phi)
    bounded = np.minimum(alpha0, (math.sqrt(2.0 * params.c) / np.where(gap > 0, gap, 1.0)) ** 2)
    alpha = np.where(ok & (phi <= params.phi_bound) & (gap > 0.0), bounded, alpha0)
    return np.maximum(alpha, TINY)


def _cap(dist: FloatArray, sensed: BoolArray, params: AgentParams) -> FloatArray:
    """The step cap of every agent (``step.step_cap``)."""
    n = dist.shape[0]
    if params.step_fraction == 0.0:
        return np.full(n, math.inf)
    r_safe = params.potential.r_safe
    nearest_free = np.min(np.where(sensed & (dist > r_safe), dist, math.inf), axis=1)
    cap = params.step_fraction * (np.minimum(nearest_free, params.sensing_radius) - r_safe)
    crowded = np.any(sensed & (dist <= r_safe), axis=1)
    return np.where(crowded, np.minimum(cap, params.step_fraction * r_safe), cap)


def _subsets(width: int, d: int) -> IntArray:
    out = np.array(list(itertools.combinations(range(width), d)), dtype=np.intp)
    return out.reshape(-1, d)


def _segments(n: int, agent: IntArray, values: FloatArray, ufunc: np.ufunc,
              empty: float) -> FloatArray:
    """``ufunc`` reduced over each agent's entries of ``values`` (``agent`` ascending);
    ``empty`` for an agent without any."""
    out = np.full(n, empty)
    if agent.size:
        starts = np.flatnonzero(np.r_[True, agent[1:] != agent[:-1]])
        out[agent[starts]] = ufunc.reduceat(values, starts)
    return out


def _slab(v: FloatArray, q: FloatArray, a: FloatArray, used: BoolArray, lam: FloatArray,
          graph: Graph) -> FloatArray:
    """The slab certificate δ of every agent (``estimator.slab_bound``): the farthest vertex
    of the polytope of gradients consistent with every neighbour's slab. Computed over the
    (agent, d-subset of its used neighbours) pairs only."""
    n, width = used.shape
    d = v.shape[2]
    if np.array_equal(used, graph.mask):  # every neighbour usable: the graph's own subsets
        agent, flat = graph.subsets
    else:
        sub = _subsets(width, d)
        agent, which = np.nonzero(np.all(used[:, sub], axis=2))
        flat = agent[:, None] * width + sub[which]
    signs = sign_patterns(d)  # (V, d)
    qs, as_ = q.reshape(-1)[flat], a.reshape(-1)[flat]  # (P, d)
    rhs = qs[:, None, :] + signs[None] * as_[:, None, :]
    dets, verts = vertices(v.reshape(-1, d)[flat], rhs)  # (P,), (P, V, d): as slab_bound
    good = np.abs(dets) > 1e-8
    if not np.all(good):
        agent, verts = agent[good], verts[good]
    far = np.linalg.norm(verts - lam[agent][:, None, :], axis=2)  # (P, V)
    parallelotope = _segments(n, agent, np.max(far, axis=1), np.minimum, math.inf)
    vn = v[agent]  # (P, M, d): the projection of each vertex on every neighbour direction
    proj = sum(verts[:, :, j, None] * vn[:, None, :, j] for j in range(d))  # (P, V, M)
    limit = a + FEASIBILITY_RTOL * (1.0 + np.abs(q) + a)
    limit = np.where(used, limit, math.inf)  # no constraint from an unused slot
    outside = np.abs(proj - q[agent][:, None, :]) > limit[agent][:, None, :]
    inside = ~np.any(outside, axis=2)
    farthest = _segments(n, agent, np.max(np.where(inside, far, -math.inf), axis=1),
                         np.maximum, -math.inf)
    # No vertex inside (L too small for the data): the parallelotope, as slab_bound does.
    return np.where(farthest > -math.inf, farthest, parallelotope)
