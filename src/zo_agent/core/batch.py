"""Every agent's step of one iteration at once: :func:`~zo_agent.core.step.agent_step`
vectorised over the agents.

The same equations as the per-agent step with its default estimator Λ: eq.
(gradientEstimate) with the same robust filter and eigen-cut (:mod:`.estimator`), φ and ∇φ
of the chosen barrier (:mod:`.formation`), λ, α, the step cap, u = −α p, the slab
certificate δ and δ̄. The agents' neighbour lists are padded to the largest degree (a mask
marks the real slots) and the range sensor is the full distance matrix, so one iteration is
a few dozen array operations whatever n is.

Layout: every array has its long axis (agents, sensed pairs, subsets) last and a vector's
components first, (d, ..., n): numpy's inner loops then run over agents, where the
(n, M, d) layout spends its time in loops of length 2 or 3 (1.6 times slower at n = 61, 2.2
at n = 127, with certificates). Λ uses the closed forms of :mod:`.scalar` (eigenvalues and
the adjugate of the d × d normal matrix) rather than a stacked eigh. The slab certificate
is the exception: its (agent, subset) pairs, 2^d vertices each, each checked against every
slab, are a loop compiled by numba (:func:`_farthest_vertices`, the same operations in the
same order as the numpy code it replaced, whose 40-odd array operations on arrays of a few
thousand numbers took half of an iteration at n = 61).

It equals the per-agent step up to rounding (sums and solves in another order; tested to
1e-12 on random groups). The nodes, the bit-exact engine of the simulator and ``zo-verify``
keep calling :func:`~zo_agent.core.step.agent_step`; this is the engine of sweeps.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from zo_agent.core.estimator import FEASIBILITY_RTOL, EstimateStatus, sign_patterns
from zo_agent.core.formation import COINCIDENT, MAX_LOG, SIGMAS, TINY, PotentialParams
from zo_agent.core.scalar import njit, solve_symmetric3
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
    def slots(self) -> tuple[IntArray, BoolArray]:
        """``neighbours`` and ``mask`` slot-major, (M, n): the layout of the step's arrays."""
        return np.ascontiguousarray(self.neighbours.T), np.ascontiguousarray(self.mask.T)

    @functools.cached_property
    def c_slots(self) -> FloatArray:
        """``c`` component-first and slot-major, (d, M, n)."""
        return np.ascontiguousarray(np.transpose(self.c, (2, 1, 0)))

    @functools.cached_property
    def subsets(self) -> tuple[IntArray, IntArray]:
        """Every (agent, d-subset of its neighbour slots): the agents (P,), ascending, and
        the subsets' slots (P, d)."""
        width = self.mask.shape[1]
        sub = _subsets(width, self.c.shape[2])
        agent, which = np.nonzero(np.all(self.mask[:, sub], axis=2))
        return agent, sub[which]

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


#: A vector per agent (or per pair, per slot) as one array with its d components first,
#: (d, ...): numpy's inner loops then run over agents, not over 2 or 3 components, and one
#: call treats every component.
Components = FloatArray


def _batch_step(x: FloatArray, y: FloatArray, graph: Graph, params: AgentParams,
                certify: bool) -> BatchResult:
    n = x.shape[0]
    xs = np.ascontiguousarray(x.T)  # (d, n)
    self_ok = np.all(np.isfinite(xs), axis=0)
    grad_est, status, used, v, q, dist_nb = _estimate(xs, y, graph, params, self_ok)
    ok = status == EstimateStatus.OK
    rel = xs[:, None, :] - xs[:, :, None]  # rel[:, i, k] = x_k − x_i, the range sensor
    dist = np.sqrt(_sum_sq(rel))
    sensed = dist <= params.sensing_radius  # False for a non-finite relative position
    np.fill_diagonal(sensed, False)
    phi, grad_phi, nearest = _potential(xs, graph, rel, dist, sensed, params.potential)
    diff = grad_est - grad_phi
    gap = _scaled_norm(diff)
    if params.formation:
        lam = _weight(gap, _scaled_norm(grad_phi), phi, ok, params)
    else:
        lam = np.where(ok, 1.0, 0.0)
    alpha = _step_size(gap, phi, ok, params)
    lam = np.where(nearest <= params.potential.r_safe, 0.0, lam)
    mu = 1.0 - lam
    p = lam * grad_est + mu * grad_phi
    norm_p = _scaled_norm(p)
    cap = _cap(dist, sensed, params)
    alpha_eff = np.where((norm_p > 0.0) & (alpha * norm_p > cap), cap / norm_p, alpha)
    u = -alpha_eff * p
    delta = np.full(n, math.inf)
    if certify:
        a = 0.5 * params.lipschitz * dist_nb
        delta = np.where(ok, _slab(v, q, a, used, grad_est, graph), math.inf)
    delta = np.where(delta >= 0.0, delta, math.inf)  # NaN from absurd readings: not certified
    dbar = delta + mu * np.sqrt(_sum_sq(diff))
    dbar = np.where(dbar >= 0.0, dbar, math.inf)
    n_used = np.count_nonzero(used, axis=0)
    # Without a position nothing is defined: hold still (as agent_step does).
    zero = ~self_ok
    u_n, est_n, phi_n, p_n = (np.ascontiguousarray(vec.T) for vec in (u, grad_est, grad_phi, p))
    for arr in (u_n, est_n, phi_n, p_n):
        arr[zero] = 0.0
    for arr, hold in ((lam, 0.0), (alpha, 0.0), (alpha_eff, 0.0), (phi, math.inf),
                      (delta, math.inf), (dbar, math.inf)):
        arr[zero] = hold
    status = np.where(zero, int(EstimateStatus.INVALID_SELF), status)
    n_used = np.where(zero, 0, n_used)
    return BatchResult(u_n, est_n, phi_n, p_n, lam, alpha, alpha_eff, phi, delta, dbar, status,
                       n_used)


def _sum_sq(vec: Components) -> FloatArray:
    """Σ_j vec_j² over the first axis, in component order (as numpy's norm over a last axis
    of 2 or 3)."""
    out: FloatArray = np.add.reduce(vec * vec, axis=0)
    return out


def _estimate(xs: Components, y: FloatArray, graph: Graph, params: AgentParams,
              self_ok: BoolArray) -> tuple[Components, IntArray, BoolArray, Components,
                                           FloatArray, FloatArray]:
    """Λ of every agent (:func:`~zo_agent.core.estimator.estimate_gradient`, by the closed
    forms of :func:`zo_agent.core.scalar.gradient`); also the used-slot mask, the unit
    directions v (d, M, n), the quotients q and the distances (M, n: slot, agent)."""
    d = xs.shape[0]
    nb, mask = graph.slots
    xn = xs[:, nb]  # (d, M, n)
    yn = y[nb]
    self_ok = self_ok & np.isfinite(y)
    finite = mask & np.isfinite(yn) & np.all(np.isfinite(xn), axis=0)
    diff = np.where(finite, xn - xs[:, None, :], 0.0)
    dist = np.sqrt(_sum_sq(diff))
    used = finite & (dist > params.min_distance) & np.isfinite(dist) & self_ok[None, :]
    safe = np.where(used, dist, 1.0)
    v = np.where(used, diff / safe, 0.0)
    q = np.where(used, (yn - y[None, :]) / safe, 0.0)
    normal = np.einsum("imn,jmn->ijn", v, v)  # (d, d, n): Σ over slots of v vᵀ
    b = np.einsum("imn,mn->in", v, q)
    w_min, w_max, grad = _solve_normal(normal, b)
    trusted = w_min >= w_max / params.cond_limit
    enough = np.count_nonzero(used, axis=0) >= d
    good = self_ok & enough & trusted & np.all(np.isfinite(grad), axis=0)
    status = np.where(good, int(EstimateStatus.OK), int(EstimateStatus.DEGENERATE))
    status = np.where(self_ok, status, int(EstimateStatus.INVALID_SELF))
    used = used & self_ok[None, :]
    return np.where(good, grad, 0.0), status, used, v, q, dist


def _solve_normal(normal: FloatArray, b: Components) -> tuple[FloatArray, FloatArray,
                                                              Components]:
    """The smallest and largest eigenvalues of every agent's normal matrix (d, d, n) and
    N⁻¹ b, in closed form (:func:`zo_agent.core.scalar.gradient` and ``_solve3``,
    elementwise)."""
    if b.shape[0] == 2:
        n00, n01, n11 = normal[0, 0], normal[0, 1], normal[1, 1]
        half = 0.5 * (n00 + n11)
        rad = np.hypot(0.5 * (n00 - n11), n01)
        det = n00 * n11 - n01 * n01
        return half - rad, half + rad, np.stack([(n11 * b[0] - n01 * b[1]) / det,
                                                 (n00 * b[1] - n01 * b[0]) / det])
    a00, a01, a02 = normal[0]
    a11, a12, a22 = normal[1, 1], normal[1, 2], normal[2, 2]
    m = (a00 + a11 + a22) / 3.0
    off = a01 * a01 + a02 * a02 + a12 * a12
    p2 = (a00 - m) ** 2 + (a11 - m) ** 2 + (a22 - m) ** 2 + 2.0 * off
    p = np.sqrt(p2 / 6.0)
    flat = p2 <= 0.0
    sp = np.where(flat, 1.0, p)
    c00, c11, c22 = (a00 - m) / sp, (a11 - m) / sp, (a22 - m) / sp
    e01, e02, e12 = a01 / sp, a02 / sp, a12 / sp
    det_b = (c00 * (c11 * c22 - e12 * e12) - e01 * (e01 * c22 - e12 * e02)
             + e02 * (e01 * e12 - c11 * e02))
    angle = np.arccos(np.clip(0.5 * det_b, -1.0, 1.0)) / 3.0
    w_max = np.where(flat, m, m + 2.0 * p * np.cos(angle))
    w_min = np.where(flat, m, m + 2.0 * p * np.cos(angle + 2.0 * math.pi / 3.0))
    return w_min, w_max, np.stack(solve_symmetric3(a00, a01, a02, a11, a12, a22, *b))


def _per_agent(n: int, agent: IntArray, values: FloatArray) -> FloatArray:
    """Σ over each agent's pairs of ``values``, (P,) or (d, P), in pair order."""
    if values.ndim == 1:
        return np.bincount(agent, weights=values, minlength=n).astype(np.float64)
    return np.stack([np.bincount(agent, weights=t, minlength=n) for t in values])


def _potential(xs: Components, graph: Graph, rel: Components, dist: FloatArray,
               sensed: BoolArray, pp: PotentialParams) -> tuple[FloatArray, Components,
                                                                 FloatArray]:
    """φ, ∇φ and the nearest sensed distance of every agent
    (:func:`~zo_agent.core.formation.formation_potential`). The barrier is computed over
    the sensed pairs only (about a tenth of the distance matrix in a formed lattice)."""
    n = dist.shape[0]
    nb, mask = graph.slots
    xn = xs[:, nb]  # (d, M, n)
    heard = mask & np.all(np.isfinite(xn), axis=0) & np.all(np.isfinite(graph.c_slots), axis=0)
    err = np.where(heard, xs[:, None, :] - xn - graph.c_slots, 0.0)
    gamma = np.sum(_sum_sq(err), axis=0)
    grad_gamma = 2.0 * np.sum(err, axis=1)
    nearest = np.min(np.where(sensed, dist, math.inf), axis=1)
    agent, other = np.nonzero(sensed)  # pairs in agent order, then the other's index
    rel_p, dist_p = rel[:, agent, other], dist[agent, other]
    inside = dist_p <= pp.r_safe
    any_inside = np.bincount(agent[inside], minlength=n) > 0
    escape = _escape(n, agent, rel_p, dist_p, inside, grad_gamma, pp)
    t = np.clip((dist_p - pp.r_safe) / pp.margin, 0.0, 1.0)
    b, db = t * t * (3.0 - 2.0 * t), 6.0 * t * (1.0 - t) / pp.margin
    active = db > 0.0
    agent, b, db = agent[active], b[active], db[active]
    unit_away = -rel_p[:, active] / np.maximum(dist_p[active], 1e-300)
    log_beta = _per_agent(n, agent, np.log(b))
    beta = np.exp(log_beta)
    if pp.kind == "exponential":
        dlog_beta = _per_agent(n, agent, db / b * unit_away)
        scale = np.exp(-beta)
        grad = np.where(any_inside, escape, scale * (grad_gamma - gamma * beta * dlog_beta))
        return gamma * scale, grad, nearest
    rho = pp.offset
    if pp.kind == "additive":
        value = gamma + rho * _per_agent(n, agent, 1.0 / b - 1.0)
        grad = grad_gamma - rho * _per_agent(n, agent, db / (b * b) * unit_away)
        fine = np.isfinite(value)
        fallback = grad
    else:  # the ratio barrier (γ + ρ)/β − ρ
        dlog_beta = _per_agent(n, agent, db / b * unit_away)
        fallback = grad_gamma - np.where(dlog_beta == 0.0, 0.0, (gamma + rho) * dlog_beta)
        inv_beta = np.exp(-log_beta)
        value = (gamma + rho) * inv_beta - rho
        grad = inv_beta * fallback
        fine = (-log_beta < MAX_LOG) & np.isfinite(gamma) & np.isfinite(value)
    fine = fine & np.all(np.isfinite(grad), axis=0)
    # Beyond floating point: φ = ∞ and ∇φ of unit length in its own direction.
    phi = np.where(fine & ~any_inside, np.maximum(value, 0.0), math.inf)
    if not np.all(fine):
        grad = np.where(fine, grad, _unit(fallback))
    return phi, np.where(any_inside, escape, grad), nearest


def _escape(n: int, agent: IntArray, rel: Components, dist: FloatArray, inside: BoolArray,
            grad_gamma: Components, pp: PotentialParams) -> Components:
    """∇φ inside r_safe (``formation._escape``), from the sensed pairs: unit vectors towards
    the violators, each agent's own ∇γ for coincident ones, e_1 when they cancel (agents
    without a violator: whatever; the caller uses only the others)."""
    if not np.any(inside):
        return np.zeros_like(grad_gamma)
    grad = _per_agent(n, agent[inside], rel[:, inside] / np.maximum(dist[inside], 1e-300))
    coincident = np.bincount(agent[inside & (dist <= COINCIDENT * pp.r_safe)], minlength=n)
    tie = _unit(grad_gamma)
    tie[0] = np.where(np.any(tie != 0.0, axis=0), tie[0], 1.0)
    grad = np.where(coincident > 0, grad + coincident * tie, grad)
    still = ~np.any(grad != 0.0, axis=0)
    grad[:, still] = 0.0
    grad[0, still] = 1.0
    return grad


def _unit(v: Components) -> Components:
    """Elementwise ``formation.unit_vector``: v/‖v‖ without overflow; 0 stays 0."""
    v = np.nan_to_num(np.where(np.isinf(v), np.sign(v), v), nan=0.0)
    big = np.max(np.abs(v), axis=0)
    w = v / np.where(big > 0.0, big, 1.0)
    norm = np.sqrt(_sum_sq(w))
    return np.where(big > 0.0, w / np.where(norm > 0.0, norm, 1.0), 0.0)


def _scaled_norm(v: Components) -> FloatArray:
    """Elementwise ``formation.scaled_norm``."""
    big = np.max(np.abs(v), axis=0)
    plain = (big == 0.0) | ~np.isfinite(big)
    return np.where(plain, big, big * np.sqrt(_sum_sq(v / np.where(plain, 1.0, big))))


def _weight(gap: FloatArray, norm_phi: FloatArray, phi: FloatArray, ok: BoolArray,
            params: AgentParams) -> FloatArray:
    """λ of every agent (``formation.formation_weight``) from ‖Λ − ∇φ‖ and ‖∇φ‖."""
    sigma = SIGMAS[params.sigma]
    sig_phi = sigma(phi)  # type: ignore[arg-type]
    if params.weight == "potential":
        lam = np.where(sig_phi <= 0.0, params.lambda0, np.minimum(
            params.lambda0, sigma(params.phi_bound) / np.where(sig_phi > 0.0, sig_phi, 1.0)))
        return np.where(ok & np.isfinite(phi), lam, 0.0)
    ratio = norm_phi / np.where(gap > 0.0, gap, 1.0) * (
        sigma(params.phi_bound) / np.where(sig_phi > 0.0, sig_phi, 1.0))
    lam = np.where((sig_phi <= 0.0) | (gap <= 0.0) | ~np.isfinite(ratio), params.lambda0,
                   np.minimum(params.lambda0, np.maximum(ratio, 0.0)))
    return np.where(ok & np.isfinite(phi), lam, 0.0)


def _step_size(gap: FloatArray, phi: FloatArray, ok: BoolArray,
               params: AgentParams) -> FloatArray:
    """α of every agent (``formation.step_size``) from ‖Λ − ∇φ‖."""
    alpha0 = min(1.0 / params.lipschitz_phi, 1.0 / params.lipschitz)
    ratio = math.sqrt(2.0 * params.c) / np.where(gap > 0, gap, 1.0)
    bounded = np.minimum(alpha0, ratio * ratio)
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


def _slab(v: Components, q: FloatArray, a: FloatArray, used: BoolArray, lam: Components,
          graph: Graph) -> FloatArray:
    """The slab certificate δ of every agent (``estimator.slab_bound``): the farthest vertex
    of the polytope of gradients consistent with every neighbour's slab. Computed over the
    (agent, d-subset of its used neighbours) pairs only, P of them (``v``, ``q``, ``a`` and
    ``used`` are (M, n): slot, agent), by :func:`_farthest_vertices`, compiled."""
    width = used.shape[0]
    d = len(v)
    if np.array_equal(used, graph.slots[1]):  # every neighbour usable: the graph's subsets
        agent, slots = graph.subsets
    else:
        sub = _subsets(width, d)
        agent, which = np.nonzero(np.all(used.T[:, sub], axis=2))
        slots = sub[which]
    out: FloatArray = _compiled_farthest()(
        np.ascontiguousarray(v), np.ascontiguousarray(q), np.ascontiguousarray(a),
        np.ascontiguousarray(used), np.ascontiguousarray(lam),
        np.ascontiguousarray(agent, dtype=np.intp), np.ascontiguousarray(slots, dtype=np.intp),
        np.ascontiguousarray(sign_patterns(d)))
    return out


@functools.cache
def _compiled_farthest() -> Callable[..., FloatArray]:
    """:func:`_farthest_vertices` compiled by numba (once per process, from numba's cache
    after the first time on a machine), as :mod:`.scalar` compiles the agent's step."""
    compile_ = njit()
    for helper in (_nan_max, _nan_min):  # the kernel calls them: compiled first
        globals()[helper.__name__] = compile_(helper)
    return compile_(_farthest_vertices)


def _nan_max(a: float, b: float) -> float:
    """``np.maximum(a, b)``: NaN if either is."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a > b else b


def _nan_min(a: float, b: float) -> float:
    """``np.minimum(a, b)``: NaN if either is."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a < b else b


def _farthest_vertices(v: FloatArray, q: FloatArray, a: FloatArray, used: BoolArray,
                       lam: FloatArray, agent: IntArray, slots: IntArray,
                       signs: FloatArray) -> FloatArray:
    """δ of every agent from its (agent, slots) pairs, by the operations of
    ``estimator.slab_bound`` in its order: each pair's d slabs meet in 2^d vertices
    (:func:`zo_agent.core.estimator.vertices`: Cramer's rule for d = 2, the adjugate by
    cross products for d = 3); a pair of near-parallel directions (|det| ≤ 1e-8) gives
    none. δ is the farthest distance from Λ (``lam``) of a vertex inside every used slab
    (within ``FEASIBILITY_RTOL``), or, with no such vertex, the smallest over the pairs of
    the farthest of their vertices (the parallelotope); inf for an agent without pairs.
    NaN propagates as through numpy's max and min. Plain Python until numba compiles it
    (:func:`_compiled_farthest`)."""
    d, width, n = v.shape
    patterns = signs.shape[0]
    parallelotope = np.full(n, np.inf)
    farthest = np.full(n, -np.inf)
    x = np.empty((3, patterns))
    h = np.empty(3)
    limit = np.empty((width, n))  # each used slab's half-width, with the tolerance
    for m in range(width):
        for i in range(n):
            limit[m, i] = a[m, i] + FEASIBILITY_RTOL * (1.0 + abs(q[m, i]) + a[m, i])
    for p in range(agent.shape[0]):
        ag = agent[p]
        if d == 2:
            s0, s1 = slots[p, 0], slots[p, 1]
            ra, rb, rc, re = v[0, s0, ag], v[1, s0, ag], v[0, s1, ag], v[1, s1, ag]
            det = ra * re - rb * rc
            if not abs(det) > 1e-8:
                continue
            for k in range(patterns):
                h0 = q[s0, ag] + signs[k, 0] * a[s0, ag]
                h1 = q[s1, ag] + signs[k, 1] * a[s1, ag]
                x[0, k] = (re * h0 - rb * h1) / det
                x[1, k] = (ra * h1 - rc * h0) / det
        else:
            s0, s1, s2 = slots[p, 0], slots[p, 1], slots[p, 2]
            r00, r01, r02 = v[0, s0, ag], v[1, s0, ag], v[2, s0, ag]
            r10, r11, r12 = v[0, s1, ag], v[1, s1, ag], v[2, s1, ag]
            r20, r21, r22 = v[0, s2, ag], v[1, s2, ag], v[2, s2, ag]
            # c0 = rows[1] × rows[2], c1 = rows[2] × rows[0], c2 = rows[0] × rows[1]
            c00, c01, c02 = r11 * r22 - r12 * r21, r12 * r20 - r10 * r22, r10 * r21 - r11 * r20
            c10, c11, c12 = r21 * r02 - r22 * r01, r22 * r00 - r20 * r02, r20 * r01 - r21 * r00
            c20, c21, c22 = r01 * r12 - r02 * r11, r02 * r10 - r00 * r12, r00 * r11 - r01 * r10
            det = r00 * c00 + r01 * c01 + r02 * c02
            if not abs(det) > 1e-8:
                continue
            for k in range(patterns):
                for i in range(3):
                    s = slots[p, i]
                    h[i] = q[s, ag] + signs[k, i] * a[s, ag]
                x[0, k] = (h[0] * c00 + h[1] * c10 + h[2] * c20) / det
                x[1, k] = (h[0] * c01 + h[1] * c11 + h[2] * c21) / det
                x[2, k] = (h[0] * c02 + h[1] * c12 + h[2] * c22) / det
        widest = -np.inf
        kept = -np.inf
        for k in range(patterns):
            total = 0.0
            for j in range(d):
                gap = x[j, k] - lam[j, ag]
                total = gap * gap if j == 0 else total + gap * gap
            far = np.sqrt(total)
            widest = _nan_max(widest, far) if k else far
            outside = False
            for m in range(width):
                if not used[m, ag]:
                    continue  # no constraint from an unused slot
                proj = x[0, k] * v[0, m, ag]
                for j in range(1, d):
                    proj = proj + x[j, k] * v[j, m, ag]
                if abs(proj - q[m, ag]) > limit[m, ag]:
                    outside = True
                    break
            kept = _nan_max(kept, -np.inf if outside else far)
        parallelotope[ag] = _nan_min(parallelotope[ag], widest)
        farthest[ag] = _nan_max(farthest[ag], kept)
    # No vertex inside (L too small for the data): the parallelotope, as slab_bound does.
    return np.where(farthest > -np.inf, farthest, parallelotope)
