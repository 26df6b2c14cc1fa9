"""Gradient estimate Λ from zeroth-order measurements, and certificates on its error.

Paper: "Optimization with Zeroth-Order Oracles in Formation" (Michael et al.).

* :func:`estimate_gradient` is eq. (gradientEstimate)::

      Λ^i = [Σ_j v_ji v_jiᵀ]^{-1} Σ_j (y_j − y_i)/‖x_ji‖ · v_ji

  made robust: neighbours with a non-finite position or reading, or closer than
  ``min_distance``, are dropped; the normal matrix is inverted through its
  eigen-decomposition and only directions whose eigenvalue is at least
  ``λ_max / cond_limit`` count. With fewer than d such directions the status is
  :attr:`EstimateStatus.DEGENERATE` and the caller takes a formation-only step.
  The function never raises on bad data and never returns NaN.
* :func:`theorem1_bound` is eq. (parallelogramBound) of Theorem 1 (d = 2), with the
  longer diagonal. It is only valid when Λ lies in the parallelogram, which holds
  for exactly d neighbours, not in general (README, "Where the paper cannot be
  implemented as written", item 3).
* :func:`slab_bound` is a bound that always holds: by eq. (deltaBound) each
  difference quotient q_j is within a_j = (L/2)‖x_ji‖ of ⟨v_ji, ∇f(x_i)⟩, so ∇f lies
  in the polytope P = ∩_j {g : |⟨v_ji, g⟩ − q_j| ≤ a_j}. The error ‖Λ − ∇f‖ is at most
  the distance from Λ to the farthest vertex of P, found by enumerating the vertices
  (intersections of d of the 2m bounding hyperplanes), cheap for d = 2 and 3.
"""

from __future__ import annotations

import enum
import functools
import itertools
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: Neighbours closer than this (same units as positions) are dropped as coincident.
DEFAULT_MIN_DISTANCE = 1e-6
#: Eigenvalues of the normal matrix below λ_max / DEFAULT_COND_LIMIT are not trusted.
DEFAULT_COND_LIMIT = 1e4
#: Relative tolerance for a point to count as inside the slab polytope.
FEASIBILITY_RTOL = 1e-9


class EstimateStatus(enum.IntEnum):
    """Outcome of :func:`estimate_gradient`; the integer values go into telemetry."""

    OK = 0
    #: Fewer than d usable directions (too few, collinear or coincident neighbours).
    DEGENERATE = 1
    #: The agent's own position or reading is not finite: nothing can be estimated.
    INVALID_SELF = 2


@dataclass(frozen=True)
class GradientEstimate:
    """Result of :func:`estimate_gradient`.

    Attributes:
        gradient: Λ, shape (d,), always finite; zero when ``status`` is not OK, else
            the least-squares solution restricted to the trusted eigen-directions.
        status: See :class:`EstimateStatus`.
        used: Shape (m,), which neighbours entered the estimate.
        rank: Number of trusted eigen-directions of the normal matrix (0..d).
        bound: A certified bound on the error, when the estimator knows one (the
            exact-gradient oracle: 0); None lets the caller compute :func:`slab_bound`.
    """

    gradient: FloatArray
    status: EstimateStatus
    used: BoolArray
    rank: int
    bound: float | None = None

    @property
    def ok(self) -> bool:
        return self.status is EstimateStatus.OK


def usable_neighbours(
    x_i: FloatArray,
    y_i: float,
    x_nb: FloatArray,
    y_nb: FloatArray,
    min_distance: float = DEFAULT_MIN_DISTANCE,
) -> BoolArray:
    """Mask of neighbours with finite position and reading, farther than ``min_distance``.

    Args:
        x_i: Own position, shape (d,).
        y_i: Own reading (unused except through the caller's own check).
        x_nb: Neighbour positions, shape (m, d).
        y_nb: Neighbour readings, shape (m,).
        min_distance: Coincidence threshold.

    Returns:
        Boolean mask, shape (m,).
    """
    del y_i
    finite = np.all(np.isfinite(x_nb), axis=1) & np.isfinite(y_nb)
    with np.errstate(invalid="ignore", over="ignore"):
        dist = np.linalg.norm(np.where(finite[:, None], x_nb - x_i, 0.0), axis=1)
    mask: BoolArray = finite & (dist > min_distance) & np.isfinite(dist)
    return mask


def estimate_gradient(
    x_i: npt.ArrayLike,
    y_i: float,
    x_nb: npt.ArrayLike,
    y_nb: npt.ArrayLike,
    *,
    min_distance: float = DEFAULT_MIN_DISTANCE,
    cond_limit: float = DEFAULT_COND_LIMIT,
) -> GradientEstimate:
    """Λ^i of eq. (gradientEstimate), robust to degenerate inputs.

    Args:
        x_i: Own position x_k^i, shape (d,).
        y_i: Own reading y_k^i = f_k(x_k^i).
        x_nb: Neighbour positions x_k^j, shape (m, d), any order.
        y_nb: Neighbour readings y_k^j, shape (m,).
        min_distance: Neighbours nearer than this are dropped.
        cond_limit: Largest accepted ratio λ_max/λ of the normal matrix's eigenvalues.

    Returns:
        A :class:`GradientEstimate`; never raises on bad data, never holds NaN.
    """
    xi = np.asarray(x_i, dtype=np.float64).reshape(-1)
    d = xi.shape[0]
    xn = np.asarray(x_nb, dtype=np.float64).reshape(-1, d)
    yn = np.asarray(y_nb, dtype=np.float64).reshape(-1)
    m = xn.shape[0]
    if yn.shape[0] != m:
        raise ValueError(f"{m} neighbour positions but {yn.shape[0]} neighbour readings")
    zero = np.zeros(d)
    if not (np.all(np.isfinite(xi)) and np.isfinite(y_i)):
        return GradientEstimate(zero, EstimateStatus.INVALID_SELF, np.zeros(m, bool), 0)
    used = usable_neighbours(xi, y_i, xn, yn, min_distance)
    if np.count_nonzero(used) < d:
        return GradientEstimate(zero, EstimateStatus.DEGENERATE, used, 0)
    diff = xn[used] - xi
    dist = np.linalg.norm(diff, axis=1)
    v = diff / dist[:, None]
    normal = v.T @ v
    w, u = np.linalg.eigh(normal)
    trusted = w >= w[-1] / cond_limit
    rank = int(np.count_nonzero(trusted))
    if rank < d:
        return GradientEstimate(zero, EstimateStatus.DEGENERATE, used, rank)
    with np.errstate(over="ignore", invalid="ignore"):
        q = (yn[used] - y_i) / dist
        grad = u @ ((u.T @ (v.T @ q)) / w)
    if not np.all(np.isfinite(grad)):  # overflow from absurd but finite readings
        return GradientEstimate(zero, EstimateStatus.DEGENERATE, used, rank)
    return GradientEstimate(grad, EstimateStatus.OK, used, rank)


def theorem1_bound(x_i: npt.ArrayLike, x_nb: npt.ArrayLike, lipschitz: float) -> float:
    """Theorem 1's error bound δ_k^i, eq. (parallelogramBound), for d = 2.

    δ = min over pairs (j, l) of L / |⟨v_li, v̄_ji⟩| · max(‖x_ji + x_li‖, ‖x_jl‖),
    where |⟨v_li, v̄_ji⟩| is the sine of the angle between the two directions.

    Valid when Λ lies in the parallelogram of the minimising pair, i.e. for exactly
    two neighbours; with more it can fail (see :func:`slab_bound`).

    Args:
        x_i: Own position, shape (2,).
        x_nb: Neighbour positions, shape (m, 2), m ≥ 2, all distinct from x_i.
        lipschitz: L of Assumption 2.

    Returns:
        The bound; ``inf`` when no pair of neighbours is non-parallel.

    Raises:
        ValueError: If the dimension is not 2.
    """
    xi = np.asarray(x_i, dtype=np.float64).reshape(-1)
    if xi.shape[0] != 2:
        raise ValueError(f"Theorem 1 is stated for d = 2, got d = {xi.shape[0]}")
    diff = np.asarray(x_nb, dtype=np.float64).reshape(-1, 2) - xi
    best = np.inf
    for j, k in itertools.combinations(range(diff.shape[0]), 2):
        a, b = diff[j], diff[k]
        na, nb = np.linalg.norm(a), np.linalg.norm(b)
        if na == 0.0 or nb == 0.0:
            continue
        sine = abs(a[0] * b[1] - a[1] * b[0]) / (na * nb)
        if sine <= 0.0:
            continue
        longest = max(np.linalg.norm(a + b), np.linalg.norm(b - a))
        best = min(best, lipschitz * longest / sine)
    return float(best)


@dataclass(frozen=True)
class SlabBound:
    """Result of :func:`slab_bound`.

    Attributes:
        bound: max over vertices g of the slab polytope P of ‖g − Λ‖ (``inf`` if P
            is unbounded, i.e. the directions do not span R^d).
        parallelotope: min over d-subsets of neighbours of the farthest vertex of
            their parallelotope: a looser bound, always ≥ ``bound``.
        feasible: False when P is empty (L too small for the data); ``bound`` then
            falls back to ``parallelotope``, which is no certificate either.
    """

    bound: float
    parallelotope: float
    feasible: bool


@functools.cache
def _subsets(m: int, d: int) -> npt.NDArray[np.intp]:
    """Every d-subset of range(m), one per row (cached: the same few (m, d) recur)."""
    out = np.array(list(itertools.combinations(range(m), d)), dtype=np.intp).reshape(-1, d)
    out.flags.writeable = False
    return out


@functools.cache
def sign_patterns(d: int) -> FloatArray:
    """The 2^d sign vectors (±1, …, ±1), one per row."""
    out = np.array(list(itertools.product((-1.0, 1.0), repeat=d)))
    out.flags.writeable = False
    return out


def vertices(mats: FloatArray, rhs: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Determinants and solutions of small systems, in closed form (d = 2 or 3).

    Cramer's rule (d = 2) and the adjugate by cross products (d = 3), written out element
    by element: the same operations on the same numbers give the same bits whether one
    agent's subsets are solved here or every agent's in :mod:`zo_agent.core.batch`'s
    compiled loop (``_farthest_vertices``, which writes out the same formulas), and they
    cost a few array operations instead of one LAPACK call per matrix.

    Args:
        mats: (..., d, d), rows the unit directions of d neighbours.
        rhs: (..., V, d), V right-hand sides per matrix.

    Returns:
        (det (...,), solutions (..., V, d)); rows of a singular matrix are not finite.
    """
    d = mats.shape[-1]
    r = [mats[..., i, :] for i in range(d)]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if d == 2:
            (a, b), (c, e) = (r[0][..., 0], r[0][..., 1]), (r[1][..., 0], r[1][..., 1])
            det = a * e - b * c
            inv = det[..., None]
            x0 = (e[..., None] * rhs[..., 0] - b[..., None] * rhs[..., 1]) / inv
            x1 = (a[..., None] * rhs[..., 1] - c[..., None] * rhs[..., 0]) / inv
            return det, np.stack([x0, x1], axis=-1)
        if d != 3:
            raise ValueError(f"closed-form vertices for d = 2 or 3, got d = {d}")

        def cross(u: FloatArray, w: FloatArray) -> FloatArray:
            return np.stack([u[..., 1] * w[..., 2] - u[..., 2] * w[..., 1],
                             u[..., 2] * w[..., 0] - u[..., 0] * w[..., 2],
                             u[..., 0] * w[..., 1] - u[..., 1] * w[..., 0]], axis=-1)

        c0, c1, c2 = cross(r[1], r[2]), cross(r[2], r[0]), cross(r[0], r[1])
        det = r[0][..., 0] * c0[..., 0] + r[0][..., 1] * c0[..., 1] + r[0][..., 2] * c0[..., 2]
        x = (rhs[..., 0, None] * c0[..., None, :] + rhs[..., 1, None] * c1[..., None, :]
             + rhs[..., 2, None] * c2[..., None, :])
        return det, x / det[..., None, None]


def slab_bound(
    x_i: npt.ArrayLike,
    y_i: float,
    x_nb: npt.ArrayLike,
    y_nb: npt.ArrayLike,
    lipschitz: float,
    estimate: npt.ArrayLike,
    *,
    min_distance: float = DEFAULT_MIN_DISTANCE,
) -> SlabBound:
    """An error bound on Λ that holds for any number of neighbours (README, item 3).

    Args:
        x_i: Own position, shape (d,).
        y_i: Own reading.
        x_nb: Neighbour positions, shape (m, d).
        y_nb: Neighbour readings, shape (m,).
        lipschitz: L of Assumption 2.
        estimate: Λ whose error is bounded, shape (d,).
        min_distance: Same neighbour filter as :func:`estimate_gradient`.

    Returns:
        A :class:`SlabBound`. ``inf`` bounds when fewer than d usable directions.
    """
    xi = np.asarray(x_i, dtype=np.float64).reshape(-1)
    d = xi.shape[0]
    xn = np.asarray(x_nb, dtype=np.float64).reshape(-1, d)
    yn = np.asarray(y_nb, dtype=np.float64).reshape(-1)
    lam = np.asarray(estimate, dtype=np.float64).reshape(d)
    if not (np.all(np.isfinite(xi)) and np.isfinite(y_i)):
        return SlabBound(np.inf, np.inf, False)
    used = usable_neighbours(xi, y_i, xn, yn, min_distance)
    diff = xn[used] - xi
    m = diff.shape[0]
    if m < d:
        return SlabBound(np.inf, np.inf, False)
    dist = np.linalg.norm(diff, axis=1)
    v = diff / dist[:, None]
    q = (yn[used] - y_i) / dist
    a = 0.5 * lipschitz * dist

    subsets = _subsets(m, d)  # (S, d)
    signs = sign_patterns(d)  # (2^d, d)
    mats = v[subsets]  # (S, d, d)
    rhs = q[subsets][:, None, :] + signs[None, :, :] * a[subsets][:, None, :]  # (S, 2^d, d)
    dets, verts = vertices(mats, rhs)  # (S,), (S, 2^d, d)
    # Normalised volume: |det| of unit rows is in [0, 1]; reject near-parallel subsets.
    good = np.abs(dets) > 1e-8
    if not np.any(good):
        return SlabBound(np.inf, np.inf, False)
    verts = verts[good]
    far = np.linalg.norm(verts - lam, axis=2)  # (S, 2^d)
    parallelotope = float(np.min(np.max(far, axis=1)))

    flat = verts.reshape(-1, d)
    resid = np.abs(flat @ v.T - q)  # (V, m)
    tol = FEASIBILITY_RTOL * (1.0 + np.abs(q) + a)
    inside = np.all(resid <= a + tol, axis=1)
    if not np.any(inside):
        return SlabBound(parallelotope, parallelotope, False)
    return SlabBound(float(np.max(far.reshape(-1)[inside])), parallelotope, True)
