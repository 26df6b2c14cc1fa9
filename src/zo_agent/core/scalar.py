"""One agent's step in plain Python floats, for d = 2 and 3: the equations of the numpy
path of :func:`zo_agent.core.step.agent_step`, at a quarter to a seventh of its cost.

An agent's inputs are a handful of 2- or 3-vectors, and a numpy call on a 2-element array
costs about a microsecond whatever it computes, so the numpy path spends most of its time
in call overhead. Here every quantity is a Python float, 2-vectors padded with a zero third
component (adding 0.0 changes no rounding), so one code path serves both dimensions:

* Λ (eq. gradientEstimate): the normal matrix N = Σ v vᵀ is d × d, so its eigenvalues are
  closed-form (the quadratic for d = 2, the trigonometric solution for d = 3) and, when
  every eigen-direction is trusted (rank d, the only case the step uses), the eigen-solve
  equals N⁻¹ b, here by the adjugate. The eigen-cut is the numpy path's: the smallest
  eigenvalue must be at least λ_max / cond_limit.
* φ, ∇φ, λ, α and the step cap: the formulas of :mod:`.formation` and :mod:`.step`, term
  by term.
* The slab certificate δ (:func:`.estimator.slab_bound`): instead of solving all
  2^d·C(m, d) candidate vertices and testing each against all m slabs, the polytope P is
  built by clipping the parallelotope of d slabs with the others' half-spaces
  (:func:`certificate`; for d = 2 Sutherland–Hodgman on a cycle, :func:`certificate_2d`),
  O(m · |P|), with the enumeration's feasibility tolerance. The farthest vertices are then
  solved again from their own constraint planes by :func:`.estimator.vertices`' formulas.

Anything out of the ordinary raises :class:`Fallback` inside and returns None, and the
caller takes the numpy path, which is the reference: an input not finite (a dropped reading,
a lost pose) or beyond :data:`SANE` (where Python and numpy overflow differently), a sensed
agent within r_safe (the escape), the paper's exponential collision term, a non-finite φ,
an empty P (L too small for the data), a plane through a vertex, or a farthest vertex
solved from a near-parallel subset (which the enumeration leaves out). The two paths agree
to 1e-12 (``test/zo_agent/test_scalar.py``); both are deterministic, so the nodes and the
simulator, which call the same function, still agree bit for bit.
"""

from __future__ import annotations

import functools
import itertools
import math
from typing import TYPE_CHECKING, TypeVar

import numpy as np
import numpy.typing as npt

from zo_agent.core.estimator import FEASIBILITY_RTOL, EstimateStatus
from zo_agent.core.formation import SIGMAS

if TYPE_CHECKING:
    from zo_agent.core.step import AgentParams

FloatArray = npt.NDArray[np.float64]
Vec = list[float]
#: A float, or an array of them (the batch engine's every agent at once).
F = TypeVar("F", float, FloatArray)

#: Inputs whose magnitude exceeds this take the numpy path.
SANE = 1e100
#: The enumeration's test for a near-parallel pair (|det| of unit rows), :func:`slab_bound`.
PARALLEL = 1e-8


class Fallback(Exception):
    """This input is one for the numpy path (module docstring)."""


def gradient(d: int, xi: Vec, yi: float, xn: list[Vec], yn: Vec, min_distance: float,
             cond_limit: float) -> tuple[Vec | None, int, list[Vec], Vec, Vec]:
    """Λ (None when degenerate), the number of used neighbours, and their unit directions,
    quotients and distances (for the certificate). Inputs are finite, and 2-vectors come
    padded with a zero third component (which changes no rounding)."""
    x0, x1, x2 = xi
    vs: list[Vec] = []
    qs: Vec = []
    ds: Vec = []
    for (a0, a1, a2), yj in zip(xn, yn, strict=True):
        e0, e1, e2 = a0 - x0, a1 - x1, a2 - x2
        dist = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        if dist > min_distance:
            vs.append([e0 / dist, e1 / dist, e2 / dist])
            qs.append((yj - yi) / dist)
            ds.append(dist)
    used = len(vs)
    if used < d:
        return None, used, vs, qs, ds
    if d == 2:
        n00 = n01 = n11 = b0 = b1 = 0.0
        for (v0, v1, _), q in zip(vs, qs, strict=True):
            n00 += v0 * v0
            n01 += v0 * v1
            n11 += v1 * v1
            b0 += v0 * q
            b1 += v1 * q
        half = 0.5 * (n00 + n11)
        rad = math.hypot(0.5 * (n00 - n11), n01)
        if not half - rad >= (half + rad) / cond_limit:
            return None, used, vs, qs, ds
        det = n00 * n11 - n01 * n01
        grad = [(n11 * b0 - n01 * b1) / det, (n00 * b1 - n01 * b0) / det, 0.0]
    else:
        grad_3 = _solve3(vs, qs, cond_limit)
        if grad_3 is None:
            return None, used, vs, qs, ds
        grad = grad_3
    if not math.isfinite(grad[0] + grad[1] + grad[2]):
        return None, used, vs, qs, ds
    return grad, used, vs, qs, ds


def _solve3(vs: list[Vec], qs: Vec, cond_limit: float) -> Vec | None:
    """N⁻¹ b for d = 3 when N's eigenvalues pass the eigen-cut (else None)."""
    a00 = a01 = a02 = a11 = a12 = a22 = b0 = b1 = b2 = 0.0
    for (v0, v1, v2), q in zip(vs, qs, strict=True):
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
        return None
    return list(solve_symmetric3(a00, a01, a02, a11, a12, a22, b0, b1, b2))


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


def potential(xi: Vec, xn: list[Vec], cn: list[Vec], rel: list[Vec], kind: str, r_safe: float,
              margin: float, rho: float) -> tuple[float, Vec, float]:
    """φ, ∇φ and the nearest sensed distance
    (:func:`.formation.formation_potential` for the additive and ratio barriers outside
    r_safe; finite, padded inputs as for :func:`gradient`)."""
    x0, x1, x2 = xi
    gamma = g0 = g1 = g2 = 0.0
    for (a0, a1, a2), (c0, c1, c2) in zip(xn, cn, strict=True):
        e0, e1, e2 = x0 - a0 - c0, x1 - a1 - c1, x2 - a2 - c2
        gamma += e0 * e0 + e1 * e1 + e2 * e2
        g0 += e0
        g1 += e1
        g2 += e2
    if not math.isfinite(gamma):
        raise Fallback  # finite inputs, but squares beyond a double
    nearest = math.inf
    barrier = p0 = p1 = p2 = 0.0  # Σ (1/b − 1) or log β; Σ b'/b² or ∇ log β (unit_away)
    top = r_safe + margin
    additive = kind == "additive"
    for r0, r1, r2 in rel:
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
    if additive:
        value = gamma + rho * barrier
        grad = [g0 - rho * p0, g1 - rho * p1, g2 - rho * p2]
    else:  # the ratio (γ + ρ)/β − ρ, with log β = barrier and ∇ log β = p
        if not -barrier < 700.0:
            raise Fallback
        inv_beta = math.exp(-barrier)
        value = (gamma + rho) * inv_beta - rho
        k = gamma + rho
        grad = [inv_beta * (g0 - (0.0 if p0 == 0.0 else k * p0)),
                inv_beta * (g1 - (0.0 if p1 == 0.0 else k * p1)),
                inv_beta * (g2 - (0.0 if p2 == 0.0 else k * p2))]
    if not math.isfinite(value + grad[0] + grad[1] + grad[2]):
        raise Fallback
    return max(value, 0.0), grad, nearest


def certificate_2d(vs: list[Vec], qs: Vec, ds: Vec, lipschitz: float, lam: Vec) -> float:
    """:func:`certificate` for d = 2, by Sutherland–Hodgman: the polygon is a cycle of
    vertices and lines[i] the constraint line (a plane bit, as in :func:`certificate`) of
    the edge from vertex i to vertex i + 1, so a vertex's lines are its two edges'. A
    third of the general clipper's cost, on the path every 2-D run takes."""
    m = len(vs)
    a = [0.5 * lipschitz * t for t in ds]
    tol = [FEASIBILITY_RTOL * (1.0 + abs(q) + t) for q, t in zip(qs, a, strict=True)]
    j, k = base = _well_conditioned(2, vs)
    wide = [t + e for t, e in zip(a, tol, strict=True)]
    (c0, c1, _), ((w0, w1, _), (z0, z1, _)) = _centre_axes(2, vs, qs, wide, base)
    # Vertices at the signs (−,−), (+,−), (+,+), (−,+) of (slab j, slab k).
    px = [c0 - w0 - z0, c0 + w0 - z0, c0 + w0 + z0, c0 - w0 + z0]
    py = [c1 - w1 - z1, c1 + w1 - z1, c1 + w1 + z1, c1 - w1 + z1]
    up_j, down_j, up_k, down_k = 1 << 2 * j, 2 << 2 * j, 1 << 2 * k, 2 << 2 * k
    lines = [down_k, up_j, up_k, down_j]
    for n in range(m):
        if n == j or n == k:
            continue
        v0, v1, _ = vs[n]
        qn, an = qs[n], a[n] + tol[n]
        s = [v0 * x + v1 * y - qn for x, y in zip(px, py, strict=True)]
        for side, line in ((1.0, 1 << 2 * n), (-1.0, 2 << 2 * n)):
            h = _cut(s, side, an)
            if h is None:
                continue
            nx: Vec = []
            ny: Vec = []
            ns: Vec = []
            nl: list[int] = []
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
    far = [(x - l0) ** 2 + (y - l1) ** 2 for x, y in zip(px, py, strict=True)]
    top = max(far) * (1.0 - 1e-6)
    best = -math.inf
    for i, f in enumerate(far):
        if f >= top:  # a candidate for the farthest: solve it exactly
            tags = _tags(lines[i - 1] | lines[i])
            if len(tags) != 2:
                raise Fallback  # two edges on one line: a degenerate polygon
            g, det = _solve(2, vs, qs, a, tags)
            if not abs(det) > PARALLEL:
                raise Fallback
            e0, e1 = g[0] - l0, g[1] - l1
            best = max(best, math.sqrt(e0 * e0 + e1 * e1))
    return best


def certificate(d: int, vs: list[Vec], qs: Vec, ds: Vec, lipschitz: float, lam: Vec) -> float:
    """δ: the farthest vertex from Λ of P = ∩_j {g : |⟨v_j, g⟩ − q_j| ≤ a_j}, a_j = (L/2)‖x_ji‖
    (:func:`.estimator.slab_bound`; module docstring).

    P is built by clipping the parallelotope of d well-conditioned slabs with the other
    slabs' half-spaces, keeping for each vertex the d constraint planes it lies on and the
    polytope's edges (two vertices of a simple polytope are adjacent when they share d − 1
    planes). The farthest vertices are then solved again from their planes by
    :func:`.estimator.vertices`' formulas, so δ has the enumeration's rounding.

    Raises:
        Fallback: P is empty (L too small for the data), no d slabs are well conditioned,
            a plane passes exactly through a vertex (P is not simple there), or the farthest
            vertex is solved from a near-parallel subset, which the enumeration leaves out.
    """
    m = len(vs)
    a = [0.5 * lipschitz * t for t in ds]
    tol = [FEASIBILITY_RTOL * (1.0 + abs(q) + t) for q, t in zip(qs, a, strict=True)]
    base = _well_conditioned(d, vs)
    signs, bits, cube_edges = _parallelotope(d)
    edges = list(cube_edges)
    # The parallelotope's vertices: its centre (the solution for the q's) plus ± a_i times
    # the columns of the inverse, one per slab; a vertex's planes as a bit set, bit 2k for
    # ⟨v_k, g⟩ = q_k + a_k and bit 2k + 1 for q_k − a_k.
    centre, axes = _centre_axes(d, vs, qs, [t + e for t, e in zip(a, tol, strict=True)], base)
    verts: list[Vec] = []
    for pattern in signs:
        g = list(centre)
        for sign, (w0, w1, w2) in zip(pattern, axes, strict=True):
            g[0] += sign * w0
            g[1] += sign * w1
            g[2] += sign * w2
        verts.append(g)
    planes = [sum(b << (2 * k) for b, k in zip(pattern, base, strict=True)) for pattern in bits]
    for k in range(m):
        if k in base:
            continue
        v0, v1, v2 = vs[k]
        qk, ak = qs[k], a[k] + tol[k]
        s = [v0 * g0 + v1 * g1 + v2 * g2 - qk for g0, g1, g2 in verts]
        for side in (1.0, -1.0):
            h = _cut(s, side, ak)
            if h is None:
                continue
            plane = 1 << (2 * k + (side < 0.0))
            index = [-1] * len(h)
            new_verts: list[Vec] = []
            new_planes: list[int] = []
            new_s: Vec = []
            for i, hi in enumerate(h):
                if hi < 0.0:
                    index[i] = len(new_verts)
                    new_verts.append(verts[i])
                    new_planes.append(planes[i])
                    new_s.append(s[i])
            new_edges: list[tuple[int, int]] = []
            fresh: list[int] = []
            for i, j in edges:
                hi, hj = h[i], h[j]
                if hi < 0.0 and hj < 0.0:
                    new_edges.append((index[i], index[j]))
                elif (hi < 0.0) != (hj < 0.0):
                    t = hi / (hi - hj)
                    gi, gj = verts[i], verts[j]
                    fresh.append(len(new_verts))
                    new_edges.append((index[i if hi < 0.0 else j], len(new_verts)))
                    new_verts.append([gi[0] + t * (gj[0] - gi[0]), gi[1] + t * (gj[1] - gi[1]),
                                      gi[2] + t * (gj[2] - gi[2])])
                    new_planes.append((planes[i] & planes[j]) | plane)
                    new_s.append(side * ak)  # on the plane: side · s = a_k
            for x, i in enumerate(fresh):  # the new face's edges
                for j in fresh[x + 1:]:
                    if (new_planes[i] & new_planes[j]).bit_count() == d - 1:
                        new_edges.append((i, j))
            verts, planes, s, edges = new_verts, new_planes, new_s, new_edges
    l0, l1, l2 = lam
    far = [math.sqrt((g0 - l0) ** 2 + (g1 - l1) ** 2 + (g2 - l2) ** 2) for g0, g1, g2 in verts]
    top = max(far)
    best = -math.inf
    for i, f in enumerate(far):
        if f >= top * (1.0 - 1e-6):  # candidates for the farthest: solve them exactly
            g, det = _solve(d, vs, qs, a, _tags(planes[i]))
            if not abs(det) > PARALLEL:
                raise Fallback
            e0, e1, e2 = g[0] - l0, g[1] - l1, g[2] - l2
            best = max(best, math.sqrt(e0 * e0 + e1 * e1 + e2 * e2))
    return best


def _cut(s: Vec, side: float, bound: float) -> Vec | None:
    """How far each vertex lies outside the half-space side · s ≤ bound (s: the vertices'
    ⟨v_k, g⟩ − q_k), inside ≤ 0; None when every vertex is inside already.

    Raises:
        Fallback: Every vertex is outside (P is empty), or one lies on the plane (P is not
            simple there).
    """
    if (max(s) if side > 0.0 else -min(s)) <= bound:
        return None
    h = [side * t - bound for t in s]
    if min(h) > 0.0 or 0.0 in h:
        raise Fallback
    return h


def _tags(bits: int) -> tuple[tuple[int, float], ...]:
    """The (neighbour, side) planes of a bit set, ascending."""
    out = []
    while bits:
        low = bits & -bits
        index = low.bit_length() - 1
        out.append((index >> 1, -1.0 if index & 1 else 1.0))
        bits ^= low
    return tuple(out)


def _well_conditioned(d: int, vs: list[Vec]) -> tuple[int, ...]:
    """d slabs whose directions span R^d well: the first, then greedily the others."""
    m = len(vs)
    x0, x1, x2 = vs[0]
    best, second = 0.0, 0
    for k in range(1, m):
        y0, y1, y2 = vs[k]
        c0, c1, c2 = x1 * y2 - x2 * y1, x2 * y0 - x0 * y2, x0 * y1 - x1 * y0
        size = c0 * c0 + c1 * c1 + c2 * c2
        if size > best:
            best, second, cross = size, k, (c0, c1, c2)
    if not best > PARALLEL * PARALLEL:
        raise Fallback
    if d == 2:
        return (0, second)
    best, third = 0.0, 0
    for k in range(1, m):
        if k != second:
            size = abs(cross[0] * vs[k][0] + cross[1] * vs[k][1] + cross[2] * vs[k][2])
            if size > best:
                best, third = size, k
    if not best > PARALLEL:
        raise Fallback
    return (0, second, third)


@functools.cache
def _parallelotope(d: int) -> tuple[tuple[tuple[float, ...], ...], tuple[tuple[int, ...], ...],
                                    tuple[tuple[int, int], ...]]:
    """The 2^d sign patterns of a parallelotope's vertices, each sign's plane bit (1 for
    +, 2 for −), and the edges (pairs of patterns that differ in one sign)."""
    signs = tuple(itertools.product((-1.0, 1.0), repeat=d))
    bits = tuple(tuple(2 if t < 0.0 else 1 for t in pattern) for pattern in signs)
    edges = tuple((i, j) for i in range(len(signs)) for j in range(i + 1, len(signs))
                  if sum(a != b for a, b in zip(signs[i], signs[j], strict=True)) == 1)
    return signs, bits, edges


def _centre_axes(d: int, vs: list[Vec], qs: Vec, a: Vec,
                 base: tuple[int, ...]) -> tuple[Vec, list[Vec]]:
    """The point where ⟨v_k, g⟩ = q_k for the d base slabs, and the shift a_k · (column k of
    the inverse) that moves it to ⟨v_k, g⟩ = q_k + a_k on slab k alone."""
    if d == 2:
        j, k = base
        ra, rb, _ = vs[j]
        rc, re, _ = vs[k]
        det = ra * re - rb * rc
        qj, qk = qs[j], qs[k]
        return ([(re * qj - rb * qk) / det, (ra * qk - rc * qj) / det, 0.0],
                [[re * a[j] / det, -rc * a[j] / det, 0.0],
                 [-rb * a[k] / det, ra * a[k] / det, 0.0]])
    i, j, k = base
    u, w, z = vs[i], vs[j], vs[k]
    c0 = (w[1] * z[2] - w[2] * z[1], w[2] * z[0] - w[0] * z[2], w[0] * z[1] - w[1] * z[0])
    c1 = (z[1] * u[2] - z[2] * u[1], z[2] * u[0] - z[0] * u[2], z[0] * u[1] - z[1] * u[0])
    c2 = (u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0])
    det = u[0] * c0[0] + u[1] * c0[1] + u[2] * c0[2]
    qi, qj, qk = qs[i], qs[j], qs[k]
    return ([(qi * c0[c] + qj * c1[c] + qk * c2[c]) / det for c in range(3)],
            [[a[i] * t / det for t in c0], [a[j] * t / det for t in c1],
             [a[k] * t / det for t in c2]])


def _solve(d: int, vs: list[Vec], qs: Vec, a: Vec,
           tags: tuple[tuple[int, float], ...]) -> tuple[Vec, float]:
    """The point on d constraint planes ((neighbour, side), ascending neighbours) and the
    determinant of their directions, by :func:`.estimator.vertices`' formulas."""
    if d == 2:
        (j, sj), (k, sk) = tags
        ra, rb, _ = vs[j]
        rc, re, _ = vs[k]
        r0 = qs[j] + sj * a[j]
        r1 = qs[k] + sk * a[k]
        det = ra * re - rb * rc
        return [(re * r0 - rb * r1) / det, (ra * r1 - rc * r0) / det, 0.0], det
    (i, si), (j, sj), (k, sk) = tags
    u, w, z = vs[i], vs[j], vs[k]
    h0, h1, h2 = qs[i] + si * a[i], qs[j] + sj * a[j], qs[k] + sk * a[k]
    c0 = (w[1] * z[2] - w[2] * z[1], w[2] * z[0] - w[0] * z[2], w[0] * z[1] - w[1] * z[0])
    c1 = (z[1] * u[2] - z[2] * u[1], z[2] * u[0] - z[0] * u[2], z[0] * u[1] - z[1] * u[0])
    c2 = (u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0])
    det = u[0] * c0[0] + u[1] * c0[1] + u[2] * c0[2]
    return [(h0 * c0[c] + h1 * c1[c] + h2 * c2[c]) / det for c in range(3)], det


def _padded(a: npt.ArrayLike, d: int) -> tuple[list[Vec], Vec]:
    """An (m, d) array as rows of 3 floats (a zero third for d = 2) and as a flat list."""
    flat: Vec = np.asarray(a, dtype=np.float64).ravel().tolist()
    if d == 3:
        return [flat[i:i + 3] for i in range(0, len(flat), 3)], flat
    return [[flat[i], flat[i + 1], 0.0] for i in range(0, len(flat), 2)], flat


def step(x_i: npt.ArrayLike, y_i: float, x_nb: npt.ArrayLike, y_nb: npt.ArrayLike,
         c_nb: npt.ArrayLike, sensed_rel: npt.ArrayLike, params: AgentParams,
         certify: bool) -> tuple[object, ...] | None:
    """:func:`zo_agent.core.step.agent_step` with its default estimator Λ, as the fields of a
    :class:`~zo_agent.core.step.StepResult` in order; None for the numpy path."""
    pp = params.potential
    x_flat: Vec = np.asarray(x_i, dtype=np.float64).ravel().tolist()
    d = len(x_flat)
    if d not in (2, 3) or pp.kind == "exponential":
        return None
    xi = x_flat if d == 3 else [x_flat[0], x_flat[1], 0.0]
    yi = float(y_i)
    xn, xn_flat = _padded(x_nb, d)
    cn, cn_flat = _padded(c_nb, d)
    rel, rel_flat = _padded(sensed_rel, d)
    yn: Vec = np.asarray(y_nb, dtype=np.float64).ravel().tolist()
    if len(yn) != len(xn) or len(cn) != len(xn) or len(xn_flat) != len(xn) * d or len(
            cn_flat) != len(cn) * d or len(rel_flat) != len(rel) * d:
        return None  # let the numpy path name the mismatch
    # Every input finite and ordinary (dropped readings, lost poses and absurd values take
    # the numpy path).
    total = (abs(yi) + sum(map(abs, x_flat)) + sum(map(abs, yn)) + sum(map(abs, xn_flat))
             + sum(map(abs, cn_flat)) + sum(map(abs, rel_flat)))
    if not total <= SANE:  # NaN is not
        return None
    try:
        grad_est, n_used, vs, qs, ds = gradient(d, xi, yi, xn, yn, params.min_distance,
                                                params.cond_limit)
        phi, grad_phi, nearest = potential(xi, xn, cn, rel, pp.kind, pp.r_safe,
                                          pp.margin, pp.offset)
    except Fallback:
        return None
    ok = grad_est is not None
    l0, l1, l2 = grad_est if grad_est is not None else (0.0, 0.0, 0.0)
    f0, f1, f2 = grad_phi
    e0, e1, e2 = l0 - f0, l1 - f1, l2 - f2
    gap = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    # λ: formation.formation_weight (φ is finite here: the escape took the numpy path).
    if not params.formation:
        lam = 1.0 if ok else 0.0
    elif not ok:
        lam = 0.0
    else:
        sigma = SIGMAS[params.sigma]
        sig_phi = sigma(phi)
        if params.weight == "potential":
            lam = (params.lambda0 if sig_phi <= 0.0
                   else min(params.lambda0, sigma(params.phi_bound) / sig_phi))
        elif sig_phi <= 0.0 or gap <= 0.0:
            lam = params.lambda0
        else:
            ratio = (math.sqrt(f0 * f0 + f1 * f1 + f2 * f2) / gap
                     * (sigma(params.phi_bound) / sig_phi))
            lam = params.lambda0 if not math.isfinite(ratio) else min(params.lambda0,
                                                                       max(ratio, 0.0))
    # α: formation.step_size.
    alpha = min(1.0 / params.lipschitz_phi, 1.0 / params.lipschitz)
    if ok and phi <= params.phi_bound and gap > 0.0:
        ratio = math.sqrt(2.0 * params.c) / gap
        alpha = min(alpha, ratio * ratio)  # inf rather than OverflowError
    alpha = max(alpha, _TINY)
    mu = 1.0 - lam
    p = [lam * l0 + mu * f0, lam * l1 + mu * f1, lam * l2 + mu * f2][:d]
    norm_p = math.sqrt(sum(t * t for t in p))
    # The step cap: step.step_cap (every sensed agent is beyond r_safe here).
    alpha_eff = alpha
    if params.step_fraction != 0.0:
        cap = params.step_fraction * (min(nearest, params.sensing_radius) - pp.r_safe)
        if norm_p > 0.0 and alpha * norm_p > cap:
            alpha_eff = cap / norm_p
    delta = math.inf
    if certify and grad_est is not None:
        try:
            delta = (certificate_2d(vs, qs, ds, params.lipschitz, grad_est) if d == 2
                     else certificate(d, vs, qs, ds, params.lipschitz, grad_est))
        except Fallback:
            return None
        if not delta >= 0.0:
            delta = math.inf
    dbar = delta + mu * gap
    if not dbar >= 0.0:
        dbar = math.inf
    status = EstimateStatus.OK if ok else EstimateStatus.DEGENERATE
    return (np.array([-alpha_eff * t for t in p]), np.array([l0, l1, l2][:d]),
            np.array(grad_phi[:d]), np.array(p), lam, alpha, alpha_eff, phi, delta, dbar,
            status, n_used)


_TINY = float(np.finfo(np.float64).tiny)
