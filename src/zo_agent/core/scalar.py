"""One agent's step in floats, for d = 2 and 3, compiled by numba: the equations of the
numpy path of :func:`zo_agent.core.step.agent_step`, at a fifth to a tenth of its cost.

An agent's inputs are a handful of 2- or 3-vectors, and a numpy call on a 2-element array
costs about a microsecond whatever it computes, so the numpy path spends most of its time
in call overhead; the same loops in plain Python cost 50 ns a step, and the certificate's
clipping has thousands of them. Here every quantity is a float in code that numba compiles
to machine code (``cache=True``: once per machine, then loaded from ``__pycache__``) at the
first step or :func:`warm_up`; before that the functions are plain Python, and with
``NUMBA_DISABLE_JIT=1`` they stay so, for a debugger. 2-vectors are padded with a zero
third component (adding 0.0 changes no rounding), so one code path serves both dimensions:

* Λ (eq. gradientEstimate): the normal matrix N = Σ v vᵀ is d × d, so its eigenvalues are
  closed-form (the quadratic for d = 2, the trigonometric solution for d = 3) and, when
  every eigen-direction is trusted (rank d, the only case the step uses), the eigen-solve
  equals N⁻¹ b, here by the adjugate. The eigen-cut is the numpy path's: the smallest
  eigenvalue must be at least λ_max / cond_limit. Or a comparison method's estimate in Λ's
  place (the simulator's exact gradient, centralised fit and two-point estimator), which
  the caller asks once and passes in, with its own bound as δ.
* φ, ∇φ, λ, α and the step cap: the formulas of :mod:`.formation` and :mod:`.step`, term
  by term.
* The slab certificate δ (:func:`.estimator.slab_bound`): instead of solving all
  2^d·C(m, d) candidate vertices and testing each against all m slabs, the polytope P is
  built by clipping the parallelotope of d slabs with the others' half-spaces
  (:func:`certificate`; for d = 2 Sutherland–Hodgman on a cycle, :func:`certificate_2d`),
  O(m · |P|), with the enumeration's feasibility tolerance. The farthest vertices are then
  solved again from their own constraint planes by :func:`.estimator.vertices`' formulas.

Anything out of the ordinary raises :class:`Fallback` inside and :func:`step` returns None,
and the caller takes the numpy path, which is the reference: an input not finite (a dropped
reading, a lost pose) or beyond :data:`SANE` (where the two paths overflow differently), a
sensed agent within r_safe (the escape), the paper's exponential collision term, a
non-finite φ, an empty P (L too small for the data), a plane through a vertex, a farthest
vertex solved from a near-parallel subset (which the enumeration leaves out), or more than
:data:`MAX_SLABS` neighbours (a vertex's planes are bits of a 64-bit integer). The two paths
agree to 1e-12 (``test/zo_agent/test_scalar.py``). Numba adds no fused multiply-adds and
does not reorder sums (no fastmath), and the nodes and the simulator call the same compiled
function, so they still agree bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
import numpy.typing as npt

from zo_agent.core.estimator import FEASIBILITY_RTOL, EstimateStatus

if TYPE_CHECKING:
    from zo_agent.core.estimator import GradientEstimate
    from zo_agent.core.step import AgentParams

FloatArray = npt.NDArray[np.float64]
#: A float, or an array of them (the batch engine's every agent at once).
F = TypeVar("F", float, FloatArray)

#: Inputs whose magnitude exceeds this take the numpy path.
SANE = 1e100
#: The enumeration's test for a near-parallel pair (|det| of unit rows), :func:`slab_bound`.
PARALLEL = 1e-8
#: More neighbours than this take the numpy path: a vertex's planes are 2 bits a slab.
MAX_SLABS = 31
_TINY = float(np.finfo(np.float64).tiny)

_Function = TypeVar("_Function", bound=Callable[..., Any])
#: The functions to compile, by the global name each is called by.
_JITTED: dict[str, Callable[..., Any]] = {}
_compiled = False


def _jit(func: _Function, name: str | None = None) -> _Function:
    """Marks a function for :func:`_compile`; until then it is plain Python."""
    _JITTED[name or func.__name__] = func
    return func


def _compile() -> None:
    """Replace every marked function by numba's compiled one (once per process, at the first
    step: the hub, the field and the tools, which never step, do not import numba at all).
    Division by zero gives inf or NaN as in numpy instead of raising; every such case is
    tested after it."""
    global _compiled
    compile_ = njit()
    for name, func in _JITTED.items():
        globals()[name] = compile_(func)
    _compiled = True


def njit() -> Callable[[Callable[..., Any]], Any]:
    """numba's compiler as this package uses it (here and in :mod:`.batch`): cached on disk
    (once per machine and source), numpy's division semantics (inf or NaN, no exception),
    no fastmath (no reordered sums or fused multiply-adds, so compiled equals Python's
    arithmetic)."""
    import numba

    return numba.njit(cache=True, error_model="numpy")


class Fallback(Exception):
    """This input is one for the numpy path (module docstring)."""


def solve_symmetric3(a00: F, a01: F, a02: F, a11: F, a12: F, a22: F, b0: F, b1: F,
                     b2: F) -> tuple[F, F, F]:
    """N⁻¹ b for the symmetric N = [[a00, a01, a02], [·, a11, a12], [·, ·, a22]] by its
    adjugate: plain arithmetic, so floats here and arrays of every agent in
    :mod:`.batch` get the same operations in the same order."""
    k00 = a11 * a22 - a12 * a12
    k01 = a02 * a12 - a01 * a22
    k02 = a01 * a12 - a02 * a11
    k11 = a00 * a22 - a02 * a02
    k12 = a01 * a02 - a00 * a12
    k22 = a00 * a11 - a01 * a01
    det = a00 * k00 + a01 * k01 + a02 * k02
    return ((k00 * b0 + k01 * b1 + k02 * b2) / det, (k01 * b0 + k11 * b1 + k12 * b2) / det,
            (k02 * b0 + k12 * b1 + k22 * b2) / det)


_solve_symmetric3 = _jit(solve_symmetric3, "_solve_symmetric3")


@_jit
def gradient(d: int, xi: FloatArray, yi: float, xn: FloatArray, yn: FloatArray,
             min_distance: float, cond_limit: float) -> tuple[bool, FloatArray, int, FloatArray,
                                                                FloatArray, FloatArray]:
    """Λ and whether it is defined (not degenerate), the number of used neighbours, and their
    unit directions (used, 3), quotients and distances (for the certificate). Inputs are
    finite and padded: xi (3,), xn (m, 3)."""
    m = xn.shape[0]
    vs = np.empty((m, 3))
    qs = np.empty(m)
    ds = np.empty(m)
    grad = np.zeros(3)
    used = 0
    for j in range(m):
        e0, e1, e2 = xn[j, 0] - xi[0], xn[j, 1] - xi[1], xn[j, 2] - xi[2]
        dist = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        if dist > min_distance:
            vs[used, 0], vs[used, 1], vs[used, 2] = e0 / dist, e1 / dist, e2 / dist
            qs[used] = (yn[j] - yi) / dist
            ds[used] = dist
            used += 1
    vs, qs, ds = vs[:used], qs[:used], ds[:used]
    if used < d:
        return False, grad, used, vs, qs, ds
    if d == 2:
        n00 = n01 = n11 = b0 = b1 = 0.0
        for j in range(used):
            v0, v1, q = vs[j, 0], vs[j, 1], qs[j]
            n00 += v0 * v0
            n01 += v0 * v1
            n11 += v1 * v1
            b0 += v0 * q
            b1 += v1 * q
        half = 0.5 * (n00 + n11)
        rad = math.hypot(0.5 * (n00 - n11), n01)
        if not half - rad >= (half + rad) / cond_limit:
            return False, grad, used, vs, qs, ds
        det = n00 * n11 - n01 * n01
        grad[0], grad[1] = (n11 * b0 - n01 * b1) / det, (n00 * b1 - n01 * b0) / det
    elif not _solve3(vs, qs, cond_limit, grad):
        return False, grad, used, vs, qs, ds
    if not math.isfinite(grad[0] + grad[1] + grad[2]):
        return False, grad, used, vs, qs, ds
    return True, grad, used, vs, qs, ds


@_jit
def _solve3(vs: FloatArray, qs: FloatArray, cond_limit: float, out: FloatArray) -> bool:
    """N⁻¹ b for d = 3 into ``out`` when N's eigenvalues pass the eigen-cut (else False)."""
    a00 = a01 = a02 = a11 = a12 = a22 = b0 = b1 = b2 = 0.0
    for j in range(vs.shape[0]):
        v0, v1, v2, q = vs[j, 0], vs[j, 1], vs[j, 2], qs[j]
        a00 += v0 * v0
        a01 += v0 * v1
        a02 += v0 * v2
        a11 += v1 * v1
        a12 += v1 * v2
        a22 += v2 * v2
        b0 += v0 * q
        b1 += v1 * q
        b2 += v2 * q
    # Eigenvalues of a symmetric 3 × 3 matrix (Smith 1961): N = m I + p B, det B = 2 cos 3θ.
    m = (a00 + a11 + a22) / 3.0
    off = a01 * a01 + a02 * a02 + a12 * a12
    p2 = (a00 - m) ** 2 + (a11 - m) ** 2 + (a22 - m) ** 2 + 2.0 * off
    if p2 <= 0.0:
        w_max = w_min = m
    else:
        p = math.sqrt(p2 / 6.0)
        c00, c11, c22 = (a00 - m) / p, (a11 - m) / p, (a22 - m) / p
        e01, e02, e12 = a01 / p, a02 / p, a12 / p
        det_b = (c00 * (c11 * c22 - e12 * e12) - e01 * (e01 * c22 - e12 * e02)
                 + e02 * (e01 * e12 - c11 * e02))
        r = max(-1.0, min(1.0, 0.5 * det_b))
        phi = math.acos(r) / 3.0
        w_max = m + 2.0 * p * math.cos(phi)
        w_min = m + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    if not w_min >= w_max / cond_limit:
        return False
    out[0], out[1], out[2] = _solve_symmetric3(a00, a01, a02, a11, a12, a22, b0, b1, b2)
    return True


@_jit
def potential(xi: FloatArray, xn: FloatArray, cn: FloatArray, rel: FloatArray, additive: bool,
              r_safe: float, margin: float, rho: float) -> tuple[float, FloatArray, float]:
    """φ, ∇φ (3,) and the nearest sensed distance
    (:func:`.formation.formation_potential` for the additive and ratio barriers outside
    r_safe; finite, padded inputs as for :func:`gradient`)."""
    x0, x1, x2 = xi[0], xi[1], xi[2]
    gamma = g0 = g1 = g2 = 0.0
    for j in range(xn.shape[0]):
        e0 = x0 - xn[j, 0] - cn[j, 0]
        e1 = x1 - xn[j, 1] - cn[j, 1]
        e2 = x2 - xn[j, 2] - cn[j, 2]
        gamma += e0 * e0 + e1 * e1 + e2 * e2
        g0 += e0
        g1 += e1
        g2 += e2
    if not math.isfinite(gamma):
        raise Fallback  # finite inputs, but squares beyond a double
    nearest = math.inf
    barrier = p0 = p1 = p2 = 0.0  # Σ (1/b − 1) or log β; Σ b'/b² or ∇ log β (unit_away)
    top = r_safe + margin
    for k in range(rel.shape[0]):
        r0, r1, r2 = rel[k, 0], rel[k, 1], rel[k, 2]
        r = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        if r < nearest:
            nearest = r
        if r >= top:
            continue
        if r <= r_safe:
            raise Fallback  # the escape
        t = (r - r_safe) / margin
        b = t * t * (3.0 - 2.0 * t)
        db = 6.0 * t * (1.0 - t) / margin
        if not db > 0.0:  # t rounded to 1 just below r_safe + margin: inactive, as clipped
            continue
        if additive:
            barrier += 1.0 / b - 1.0
            w = db / (b * b)
        else:
            barrier += math.log(b)
            w = db / b
        p0 += w * (-r0 / r)
        p1 += w * (-r1 / r)
        p2 += w * (-r2 / r)
    g0, g1, g2 = 2.0 * g0, 2.0 * g1, 2.0 * g2
    grad = np.empty(3)
    if additive:
        value = gamma + rho * barrier
        grad[0], grad[1], grad[2] = g0 - rho * p0, g1 - rho * p1, g2 - rho * p2
    else:  # the ratio (γ + ρ)/β − ρ, with log β = barrier and ∇ log β = p
        if not -barrier < 700.0:
            raise Fallback
        inv_beta = math.exp(-barrier)
        value = (gamma + rho) * inv_beta - rho
        numerator = gamma + rho
        grad[0] = inv_beta * (g0 - (0.0 if p0 == 0.0 else numerator * p0))
        grad[1] = inv_beta * (g1 - (0.0 if p1 == 0.0 else numerator * p1))
        grad[2] = inv_beta * (g2 - (0.0 if p2 == 0.0 else numerator * p2))
    if not math.isfinite(value + grad[0] + grad[1] + grad[2]):
        raise Fallback
    return max(value, 0.0), grad, nearest


@_jit
def certificate_2d(vs: FloatArray, qs: FloatArray, ds: FloatArray, lipschitz: float,
                   lam: FloatArray) -> float:
    """:func:`certificate` for d = 2, by Sutherland–Hodgman: the polygon is a cycle of
    vertices and lines[i] the constraint line (a plane bit, as in :func:`certificate`) of
    the edge from vertex i to vertex i + 1, so a vertex's lines are its two edges'. A
    third of the general clipper's cost, on the path every 2-D run takes."""
    m = vs.shape[0]
    if m > MAX_SLABS:
        raise Fallback
    a = 0.5 * lipschitz * ds
    tol = FEASIBILITY_RTOL * (1.0 + np.abs(qs) + a)
    j, k, _ = _well_conditioned(2, vs)
    axes = np.empty((2, 3))
    c0, c1, _ = _centre_axes(2, vs, qs, a + tol, j, k, 0, axes)
    w0, w1, z0, z1 = axes[0, 0], axes[0, 1], axes[1, 0], axes[1, 1]
    # Vertices at the signs (−,−), (+,−), (+,+), (−,+) of (slab j, slab k).
    px = [c0 - w0 - z0, c0 + w0 - z0, c0 + w0 + z0, c0 - w0 + z0]
    py = [c1 - w1 - z1, c1 + w1 - z1, c1 + w1 + z1, c1 - w1 + z1]
    up_j, down_j, up_k, down_k = 1 << 2 * j, 2 << 2 * j, 1 << 2 * k, 2 << 2 * k
    lines = [down_k, up_j, up_k, down_j]
    for n in range(m):
        if n == j or n == k:
            continue
        v0, v1 = vs[n, 0], vs[n, 1]
        qn, an = qs[n], a[n] + tol[n]
        s = [v0 * px[i] + v1 * py[i] - qn for i in range(len(px))]
        for side in (1.0, -1.0):
            line = (1 if side > 0.0 else 2) << 2 * n
            h = _cut(s, side, an)
            if len(h) == 0:
                continue
            nx = [0.0] * 0
            ny = [0.0] * 0
            ns = [0.0] * 0
            nl = [0] * 0
            count = len(h)
            for i in range(count):
                hi = h[i]
                nxt = i + 1 if i + 1 < count else 0
                hj = h[nxt]
                if hi < 0.0:
                    nx.append(px[i])
                    ny.append(py[i])
                    ns.append(s[i])
                    nl.append(lines[i])
                    if hj < 0.0:
                        continue
                    nl.append(line)  # leaves: the clip line runs to where it enters
                elif hj < 0.0:
                    nl.append(lines[i])  # enters, along the old edge
                else:
                    continue
                t = hi / (hi - hj)
                nx.append(px[i] + t * (px[nxt] - px[i]))
                ny.append(py[i] + t * (py[nxt] - py[i]))
                ns.append(side * an)
            px, py, s, lines = nx, ny, ns, nl
    l0, l1 = lam[0], lam[1]
    far = [(px[i] - l0) ** 2 + (py[i] - l1) ** 2 for i in range(len(px))]
    top = max(far) * (1.0 - 1e-6)
    best = -math.inf
    g = np.empty(3)
    for i in range(len(far)):
        if far[i] >= top:  # a candidate for the farthest: solve it exactly
            det = _solve(2, vs, qs, a, lines[i - 1] | lines[i], g)
            if not abs(det) > PARALLEL:
                raise Fallback  # also two edges on one line: a degenerate polygon
            e0, e1 = g[0] - l0, g[1] - l1
            best = max(best, math.sqrt(e0 * e0 + e1 * e1))
    return best


@_jit
def certificate(d: int, vs: FloatArray, qs: FloatArray, ds: FloatArray, lipschitz: float,
                lam: FloatArray) -> float:
    """δ: the farthest vertex from Λ of P = ∩_j {g : |⟨v_j, g⟩ − q_j| ≤ a_j}, a_j = (L/2)‖x_ji‖
    (:func:`.estimator.slab_bound`; module docstring).

    P is built by clipping the parallelotope of d well-conditioned slabs with the other
    slabs' half-spaces, keeping for each vertex the d constraint planes it lies on and the
    polytope's edges (two vertices of a simple polytope are adjacent when they share d − 1
    planes). The farthest vertices are then solved again from their planes by
    :func:`.estimator.vertices`' formulas, so δ has the enumeration's rounding.

    Raises:
        Fallback: P is empty (L too small for the data), no d slabs are well conditioned,
            a plane passes exactly through a vertex (P is not simple there), the farthest
            vertex is solved from a near-parallel subset, which the enumeration leaves out,
            or there are more than :data:`MAX_SLABS` slabs.
    """
    m = vs.shape[0]
    if m > MAX_SLABS:
        raise Fallback
    a = 0.5 * lipschitz * ds
    tol = FEASIBILITY_RTOL * (1.0 + np.abs(qs) + a)
    base = _well_conditioned(d, vs)
    # The parallelotope's vertices: its centre (the solution for the q's) plus ± a_i times
    # the columns of the inverse, one per slab, in the order of itertools.product((−1, 1),
    # repeat=d) (the last slab's sign changes fastest); a vertex's planes as a bit set, bit
    # 2k for ⟨v_k, g⟩ = q_k + a_k and bit 2k + 1 for q_k − a_k.
    axes = np.empty((d, 3))
    c0, c1, c2 = _centre_axes(d, vs, qs, a + tol, base[0], base[1], base[2], axes)
    verts = [(0.0, 0.0, 0.0)] * 0
    planes = [0] * 0
    for pattern in range(1 << d):
        g0, g1, g2, bits = c0, c1, c2, 0
        for c in range(d):
            plus = (pattern >> (d - 1 - c)) & 1
            sign = 1.0 if plus else -1.0
            g0 += sign * axes[c, 0]
            g1 += sign * axes[c, 1]
            g2 += sign * axes[c, 2]
            bits |= (1 if plus else 2) << (2 * base[c])
        verts.append((g0, g1, g2))
        planes.append(bits)
    edges = [(i, j) for i in range(1 << d) for j in range(i + 1, 1 << d)
             if _popcount(i ^ j) == 1]
    for k in range(m):
        if k == base[0] or k == base[1] or k == base[2]:
            continue
        v0, v1, v2 = vs[k, 0], vs[k, 1], vs[k, 2]
        qk, ak = qs[k], a[k] + tol[k]
        s = [v0 * g[0] + v1 * g[1] + v2 * g[2] - qk for g in verts]
        for side in (1.0, -1.0):
            h = _cut(s, side, ak)
            if len(h) == 0:
                continue
            plane = 1 << (2 * k + (0 if side > 0.0 else 1))
            index = [-1] * len(h)
            new_verts = [(0.0, 0.0, 0.0)] * 0
            new_planes = [0] * 0
            new_s = [0.0] * 0
            for i in range(len(h)):
                if h[i] < 0.0:
                    index[i] = len(new_verts)
                    new_verts.append(verts[i])
                    new_planes.append(planes[i])
                    new_s.append(s[i])
            new_edges = [(0, 0)] * 0
            fresh = [0] * 0
            for i, j in edges:
                hi, hj = h[i], h[j]
                if hi < 0.0 and hj < 0.0:
                    new_edges.append((index[i], index[j]))
                elif (hi < 0.0) != (hj < 0.0):
                    t = hi / (hi - hj)
                    gi, gj = verts[i], verts[j]
                    fresh.append(len(new_verts))
                    new_edges.append((index[i if hi < 0.0 else j], len(new_verts)))
                    new_verts.append((gi[0] + t * (gj[0] - gi[0]), gi[1] + t * (gj[1] - gi[1]),
                                      gi[2] + t * (gj[2] - gi[2])))
                    new_planes.append((planes[i] & planes[j]) | plane)
                    new_s.append(side * ak)  # on the plane: side · s = a_k
            for x in range(len(fresh)):  # the new face's edges
                i = fresh[x]
                for y in range(x + 1, len(fresh)):
                    j = fresh[y]
                    if _popcount(new_planes[i] & new_planes[j]) == d - 1:
                        new_edges.append((i, j))
            verts, planes, s, edges = new_verts, new_planes, new_s, new_edges
    l0, l1, l2 = lam[0], lam[1], lam[2]
    far = [math.sqrt((g[0] - l0) ** 2 + (g[1] - l1) ** 2 + (g[2] - l2) ** 2) for g in verts]
    top = max(far)
    best = -math.inf
    g = np.empty(3)
    for i in range(len(far)):
        if far[i] >= top * (1.0 - 1e-6):  # candidates for the farthest: solve them exactly
            det = _solve(d, vs, qs, a, planes[i], g)
            if not abs(det) > PARALLEL:
                raise Fallback
            e0, e1, e2 = g[0] - l0, g[1] - l1, g[2] - l2
            best = max(best, math.sqrt(e0 * e0 + e1 * e1 + e2 * e2))
    return best


@_jit
def _popcount(bits: int) -> int:
    count = 0
    while bits:
        bits &= bits - 1
        count += 1
    return count


@_jit
def _cut(s: list[float], side: float, bound: float) -> list[float]:
    """How far each vertex lies outside the half-space side · s ≤ bound (s: the vertices'
    ⟨v_k, g⟩ − q_k), inside ≤ 0; empty when every vertex is inside already.

    Raises:
        Fallback: Every vertex is outside (P is empty), or one lies on the plane (P is not
            simple there).
    """
    if (max(s) if side > 0.0 else -min(s)) <= bound:
        return [0.0] * 0
    h = [side * t - bound for t in s]
    if min(h) > 0.0:
        raise Fallback
    for t in h:
        if t == 0.0:
            raise Fallback
    return h


@_jit
def _well_conditioned(d: int, vs: FloatArray) -> tuple[int, int, int]:
    """d slabs whose directions span R^d well: the first, then greedily the others (the
    third is −1 for d = 2)."""
    m = vs.shape[0]
    x0, x1, x2 = vs[0, 0], vs[0, 1], vs[0, 2]
    best, second = 0.0, 0
    cross0 = cross1 = cross2 = 0.0
    for k in range(1, m):
        y0, y1, y2 = vs[k, 0], vs[k, 1], vs[k, 2]
        c0, c1, c2 = x1 * y2 - x2 * y1, x2 * y0 - x0 * y2, x0 * y1 - x1 * y0
        size = c0 * c0 + c1 * c1 + c2 * c2
        if size > best:
            best, second, cross0, cross1, cross2 = size, k, c0, c1, c2
    if not best > PARALLEL * PARALLEL:
        raise Fallback
    if d == 2:
        return 0, second, -1
    best, third = 0.0, 0
    for k in range(1, m):
        if k != second:
            size = abs(cross0 * vs[k, 0] + cross1 * vs[k, 1] + cross2 * vs[k, 2])
            if size > best:
                best, third = size, k
    if not best > PARALLEL:
        raise Fallback
    return 0, second, third


@_jit
def _centre_axes(d: int, vs: FloatArray, qs: FloatArray, a: FloatArray, i: int, j: int, k: int,
                 axes: FloatArray) -> tuple[float, float, float]:
    """The point where ⟨v_k, g⟩ = q_k for the d base slabs (i, j[, k]), and into ``axes``
    the shift a_k · (column k of the inverse) that moves it to ⟨v_k, g⟩ = q_k + a_k on slab
    k alone."""
    if d == 2:
        ra, rb = vs[i, 0], vs[i, 1]
        rc, re = vs[j, 0], vs[j, 1]
        det = ra * re - rb * rc
        qi, qj = qs[i], qs[j]
        axes[0, 0], axes[0, 1], axes[0, 2] = re * a[i] / det, -rc * a[i] / det, 0.0
        axes[1, 0], axes[1, 1], axes[1, 2] = -rb * a[j] / det, ra * a[j] / det, 0.0
        return (re * qi - rb * qj) / det, (ra * qj - rc * qi) / det, 0.0
    c = _cofactors(vs, i, j, k)
    det = vs[i, 0] * c[0, 0] + vs[i, 1] * c[0, 1] + vs[i, 2] * c[0, 2]
    qi, qj, qk = qs[i], qs[j], qs[k]
    for col in range(3):
        axes[0, col] = a[i] * c[0, col] / det
        axes[1, col] = a[j] * c[1, col] / det
        axes[2, col] = a[k] * c[2, col] / det
    return ((qi * c[0, 0] + qj * c[1, 0] + qk * c[2, 0]) / det,
            (qi * c[0, 1] + qj * c[1, 1] + qk * c[2, 1]) / det,
            (qi * c[0, 2] + qj * c[1, 2] + qk * c[2, 2]) / det)


@_jit
def _cofactors(vs: FloatArray, i: int, j: int, k: int) -> FloatArray:
    """Rows w × z, z × u, u × w for the rows u, w, z = vs[i], vs[j], vs[k]: the columns of
    the adjugate of [u; w; z]."""
    u, w, z = vs[i], vs[j], vs[k]
    c = np.empty((3, 3))
    c[0, 0], c[0, 1], c[0, 2] = (w[1] * z[2] - w[2] * z[1], w[2] * z[0] - w[0] * z[2],
                                 w[0] * z[1] - w[1] * z[0])
    c[1, 0], c[1, 1], c[1, 2] = (z[1] * u[2] - z[2] * u[1], z[2] * u[0] - z[0] * u[2],
                                 z[0] * u[1] - z[1] * u[0])
    c[2, 0], c[2, 1], c[2, 2] = (u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2],
                                 u[0] * w[1] - u[1] * w[0])
    return c


@_jit
def _solve(d: int, vs: FloatArray, qs: FloatArray, a: FloatArray, bits: int,
           out: FloatArray) -> float:
    """Into ``out`` the point on the d constraint planes of a bit set (ascending
    neighbours), by :func:`.estimator.vertices`' formulas; the determinant of their
    directions, 0 when the set does not hold exactly d planes."""
    index = np.empty(3, dtype=np.int64)
    h = np.empty(3)
    count = 0
    while bits:
        low = bits & -bits
        bit = _popcount(low - 1)
        if count == d:
            return 0.0
        index[count] = bit >> 1
        h[count] = qs[bit >> 1] + (-1.0 if bit & 1 else 1.0) * a[bit >> 1]
        count += 1
        bits ^= low
    if count != d:
        return 0.0
    i, j = index[0], index[1]
    if d == 2:
        ra, rb = vs[i, 0], vs[i, 1]
        rc, re = vs[j, 0], vs[j, 1]
        det = ra * re - rb * rc
        out[0], out[1], out[2] = (re * h[0] - rb * h[1]) / det, (ra * h[1] - rc * h[0]) / det, 0.0
        return det
    c = _cofactors(vs, i, j, index[2])
    det = vs[i, 0] * c[0, 0] + vs[i, 1] * c[0, 1] + vs[i, 2] * c[0, 2]
    for col in range(3):
        out[col] = (h[0] * c[0, col] + h[1] * c[1, col] + h[2] * c[2, col]) / det
    return det


@_jit
def _padded(a: FloatArray) -> FloatArray:
    """An (m, d) array with a zero third column for d = 2."""
    out = np.zeros((a.shape[0], 3))
    out[:, :a.shape[1]] = a
    return out


#: The layout of :func:`_kernel`'s constants (:func:`_constants`).
_LIPSCHITZ, _LIPSCHITZ_PHI, _LAMBDA0, _PHI_BOUND, _SQUARE, _C, _ADDITIVE, _R_SAFE, _MARGIN, \
    _RHO, _SENSING, _FRACTION, _FORMATION, _POTENTIAL_RULE, _MIN_DISTANCE, _COND = range(16)


@_jit
def _kernel(xi: FloatArray, yi: float, xn: FloatArray, yn: FloatArray, cn: FloatArray,
            rel: FloatArray, k: FloatArray, certify: bool, given: FloatArray, given_ok: bool,
            given_used: int, given_delta: float) -> FloatArray:
    """The step for inputs of matching shapes (d = 2 or 3): u, Λ, ∇φ and p padded to 3 each,
    then λ, α, α_eff, φ, δ, δ̄, Λ defined (1 or 0) and the neighbours used. An empty
    ``given`` computes Λ and δ; otherwise ``given`` (d,) is the estimate instead of Λ (a
    comparison method's), with whether it is defined, its neighbours used and its δ."""
    d = xi.shape[0]
    total = abs(yi) + np.sum(np.abs(xi)) + np.sum(np.abs(yn)) + np.sum(np.abs(xn)) + np.sum(
        np.abs(cn)) + np.sum(np.abs(rel)) + np.sum(np.abs(given))
    if not total <= SANE:  # NaN is not; dropped readings, lost poses and absurd values
        raise Fallback
    x3 = np.zeros(3)
    x3[:d] = xi
    xn3 = _padded(xn)
    if given.shape[0] == 0:
        ok, lam_vec, n_used, vs, qs, ds = gradient(d, x3, yi, xn3, yn, k[_MIN_DISTANCE],
                                                   k[_COND])
        delta = math.inf
        if certify and ok:
            delta = (certificate_2d(vs, qs, ds, k[_LIPSCHITZ], lam_vec) if d == 2
                     else certificate(d, vs, qs, ds, k[_LIPSCHITZ], lam_vec))
    else:
        ok, n_used, delta = given_ok, given_used, given_delta
        lam_vec = np.zeros(3)
        lam_vec[:d] = given
    if not delta >= 0.0:
        delta = math.inf
    phi, grad_phi, nearest = potential(x3, xn3, _padded(cn), _padded(rel), k[_ADDITIVE] > 0.0,
                                       k[_R_SAFE], k[_MARGIN], k[_RHO])
    l0, l1, l2 = lam_vec[0], lam_vec[1], lam_vec[2]
    f0, f1, f2 = grad_phi[0], grad_phi[1], grad_phi[2]
    e0, e1, e2 = l0 - f0, l1 - f1, l2 - f2
    gap = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    lambda0, phi_bound = k[_LAMBDA0], k[_PHI_BOUND]
    # λ: formation.formation_weight (φ is finite here: the escape took the numpy path).
    if k[_FORMATION] == 0.0:
        lam = 1.0 if ok else 0.0
    elif not ok:
        lam = 0.0
    else:
        square = k[_SQUARE] > 0.0
        sig_phi = phi * phi if square else phi
        sig_bound = phi_bound * phi_bound if square else phi_bound
        if k[_POTENTIAL_RULE] > 0.0:
            lam = lambda0 if sig_phi <= 0.0 else min(lambda0, sig_bound / sig_phi)
        elif sig_phi <= 0.0 or gap <= 0.0:
            lam = lambda0
        else:
            ratio = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2) / gap * (sig_bound / sig_phi)
            lam = lambda0 if not math.isfinite(ratio) else min(lambda0, max(ratio, 0.0))
    # α: formation.step_size.
    alpha = min(1.0 / k[_LIPSCHITZ_PHI], 1.0 / k[_LIPSCHITZ])
    if ok and phi <= phi_bound and gap > 0.0:
        ratio = math.sqrt(2.0 * k[_C]) / gap
        alpha = min(alpha, ratio * ratio)
    alpha = max(alpha, _TINY)
    mu = 1.0 - lam
    p0, p1, p2 = lam * l0 + mu * f0, lam * l1 + mu * f1, lam * l2 + mu * f2
    norm_p = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
    # The step cap: step.step_cap (every sensed agent is beyond r_safe here).
    alpha_eff = alpha
    if k[_FRACTION] != 0.0:
        cap = k[_FRACTION] * (min(nearest, k[_SENSING]) - k[_R_SAFE])
        if norm_p > 0.0 and alpha * norm_p > cap:
            alpha_eff = cap / norm_p
    dbar = delta + mu * gap
    if not dbar >= 0.0:
        dbar = math.inf
    out = np.empty(20)
    out[0], out[1], out[2] = -alpha_eff * p0, -alpha_eff * p1, -alpha_eff * p2
    out[3], out[4], out[5] = l0, l1, l2
    out[6], out[7], out[8] = f0, f1, f2
    out[9], out[10], out[11] = p0, p1, p2
    out[12], out[13], out[14], out[15], out[16], out[17] = lam, alpha, alpha_eff, phi, delta, dbar
    out[18], out[19] = 1.0 if ok else 0.0, float(n_used)
    return out


_SIGMA_SQUARE = {"square": 1.0, "identity": 0.0}
#: :func:`_kernel`'s ``given`` when it computes Λ itself.
_NO_ESTIMATE = np.empty(0)
_last: tuple[object, FloatArray | None] = (None, None)


def _constants(params: AgentParams) -> FloatArray | None:
    """The kernel's constants for these parameters (the last ones are kept: a node or a run
    steps with one set until a parameter changes); None when the numpy path must step."""
    global _last
    last, values = _last
    if last is params:
        return values
    pp = params.potential
    values = None
    if pp.kind != "exponential" and params.sigma in _SIGMA_SQUARE:
        values = np.array([
            params.lipschitz, params.lipschitz_phi, params.lambda0, params.phi_bound,
            _SIGMA_SQUARE[params.sigma], params.c, 1.0 if pp.kind == "additive" else 0.0,
            pp.r_safe, pp.margin, pp.offset, params.sensing_radius, params.step_fraction,
            1.0 if params.formation else 0.0, 1.0 if params.weight == "potential" else 0.0,
            params.min_distance, params.cond_limit], dtype=np.float64)
    _last = (params, values)
    return values


#: The one array type the kernel is compiled for: float64, C-ordered, aligned, writable (a
#: read-only or strided input would compile another).
_F64 = np.dtype(np.float64)


def _kernel_array(a: npt.ArrayLike) -> FloatArray:
    """``a`` itself if it is already the kernel's array type, else such a copy. A node's
    inputs already are (its decoders make fresh arrays), and copying all five cost about a
    third of a step (0.6 µs per copy against 0.2 µs per check); the kernel only reads them."""
    if type(a) is np.ndarray and a.dtype is _F64 and a.flags.carray:
        return a
    return np.array(a, dtype=np.float64, order="C")


def step(x_i: npt.ArrayLike, y_i: float, x_nb: npt.ArrayLike, y_nb: npt.ArrayLike,
         c_nb: npt.ArrayLike, sensed_rel: npt.ArrayLike, params: AgentParams,
         certify: bool, estimate: GradientEstimate | None = None) -> tuple[Any, ...] | None:
    """:func:`zo_agent.core.step.agent_step`, as the fields of a
    :class:`~zo_agent.core.step.StepResult` in order; None for the numpy path. With its
    default estimator Λ, or with a comparison method's ``estimate`` in its place (its own
    bound as δ, as the numpy path takes it: no slab certificate).

    It runs once per agent and iteration around the kernel, so its own Python is kept to
    checks that cost less than a copy: with copies of the five arrays a 2-D step with 6
    neighbours took 14 µs, without them 10 µs (``bench.suite.agent_step_cost``)."""
    if not _compiled:
        _compile()
    constants = _constants(params)
    xi = _kernel_array(x_i)
    if constants is None or xi.ndim != 1 or xi.shape[0] not in (2, 3):
        return None
    d = xi.shape[0]
    xn = _kernel_array(x_nb)
    yn = _kernel_array(y_nb)
    cn = _kernel_array(c_nb)
    rel = _kernel_array(sensed_rel)
    if yn.ndim != 1:
        yn = yn.reshape(-1)
    m = yn.shape[0]
    if xn.shape != (m, d) or cn.shape != (m, d) or rel.ndim != 2 or rel.shape[1] != d:
        if xn.size != m * d or cn.size != m * d or rel.size % d:
            return None  # let the numpy path name the mismatch
        xn, cn, rel = xn.reshape(m, d), cn.reshape(m, d), rel.reshape(-1, d)
    if estimate is None:
        given, given_ok, given_used, given_delta = _NO_ESTIMATE, False, 0, math.inf
    else:
        given = np.array(estimate.gradient, dtype=np.float64, order="C")
        if given.shape != (d,) or estimate.used.shape != (m,):
            return None
        given_ok, given_used = estimate.ok, int(np.count_nonzero(estimate.used))
        given_delta = math.inf if estimate.bound is None else float(estimate.bound)
    try:
        out = _kernel(xi, float(y_i), xn, yn, cn, rel, constants, certify, given, given_ok,
                      given_used, given_delta)
    except Fallback:
        return None
    # The scalars as Python floats in one call (tolist), the vectors as views of out.
    v = out.tolist()
    if estimate is not None:
        status = estimate.status
    else:
        status = EstimateStatus.OK if v[18] > 0.0 else EstimateStatus.DEGENERATE
    return (out[0:d], out[3:3 + d], out[6:6 + d], out[9:9 + d], v[12], v[13], v[14], v[15],
            v[16], v[17], status, int(v[19]))


def warm_up() -> None:
    """Compile (or load from numba's cache) the step for both dimensions, so that a node's
    first iteration, or every process forked after this, does not pay for it."""
    from zo_agent.core.step import AgentParams

    params = AgentParams(lipschitz=4.0, lipschitz_phi=12.0)
    for d in (2, 3):
        angle = np.arange(d + 1) * 2.0 * np.pi / (d + 1)
        x_nb = np.zeros((d + 1, d))
        x_nb[:, 0], x_nb[:, 1] = 4.0 * np.cos(angle), 4.0 * np.sin(angle)
        if d == 3:
            x_nb[:, 2] = [1.0, -1.0, 1.0, -1.0]
        step(np.zeros(d), 0.0, x_nb, np.sum(x_nb, axis=1), -x_nb, x_nb, params, True)
