"""Time-varying fields f_k with their minimiser paths, exact x*_k, f*_k, L and PL constant.

Paper, Section V: f_k(x) = xᵀQx + ζ(t)ᵀx with ζ chosen so that the minimiser moves along
a path at constant speed. Here ζ_k = −2Q x*_k, so x*_k is exact and
f*_k = −x*_kᵀ Q x*_k. L = 2λ_max(Q) and the PL constant s = 2λ_min(Q) (README,
item 9; Q must be positive definite).

Two more fields:

* :class:`SinusoidalPLField`: f(x) = Σ_c (z_c² + 3 sin² z_c), z = x − x*_k: not convex,
  yet PL with s = 1/32 (Karimi, Nutini & Schmidt 2016), L = 8, f* = 0.
* :class:`PlumeField`: a smooth plume-like source, an anisotropic Gaussian dip
  −A exp(−½ zᵀ Σ⁻¹ z) stretched along the direction of motion, on a weak quadratic
  background κ‖z‖² that keeps the gradient from vanishing far away. L is bounded by
  2κ + A/σ_min²; it has no global PL constant worth stating (None).

Time is the iteration index k (the minimiser moves ``speed`` per iteration).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


class FieldError(ValueError):
    """A field or path was given inconsistent parameters."""


# ----------------------------------------------------------------------------- paths


class Path(Protocol):
    """x*_k: where the minimiser is at iteration k."""

    @property
    def dimension(self) -> int:
        """d."""
        ...

    def at(self, k: float) -> FloatArray:
        """Minimiser position at iteration k, shape (d,)."""
        ...


@dataclass(frozen=True)
class LinePath:
    """x*_k = start + k · speed · direction/‖direction‖."""

    start: tuple[float, ...]
    direction: tuple[float, ...]
    speed: float

    def __post_init__(self) -> None:
        if len(self.start) != len(self.direction):
            raise FieldError(
                f"line path start has {len(self.start)} coordinates, direction "
                f"{len(self.direction)}"
            )
        if not np.any(self.direction):
            raise FieldError(f"line path direction {self.direction} is zero")

    @property
    def dimension(self) -> int:
        return len(self.start)

    def at(self, k: float) -> FloatArray:
        u = np.asarray(self.direction, float)
        return np.asarray(self.start, float) + k * self.speed * u / np.linalg.norm(u)


@dataclass(frozen=True)
class CirclePath:
    """Constant-speed circle in the plane of the first two axes (other axes fixed)."""

    centre: tuple[float, ...]
    radius: float
    speed: float
    phase: float = 0.0

    def __post_init__(self) -> None:
        if len(self.centre) < 2:
            raise FieldError(f"circle path needs d ≥ 2, centre is {self.centre}")
        if not self.radius > 0.0:
            raise FieldError(f"circle path radius must be > 0, got {self.radius}")

    @property
    def dimension(self) -> int:
        return len(self.centre)

    def at(self, k: float) -> FloatArray:
        theta = self.phase + k * self.speed / self.radius
        out = np.asarray(self.centre, float).copy()
        out[0] += self.radius * math.cos(theta)
        out[1] += self.radius * math.sin(theta)
        return out


@dataclass(frozen=True)
class WaypointPath:
    """Constant speed along straight segments through the waypoints; holds at the end
    (or starts over from the first waypoint when ``loop``)."""

    waypoints: tuple[tuple[float, ...], ...]
    speed: float
    loop: bool = False

    def __post_init__(self) -> None:
        if len(self.waypoints) < 2:
            raise FieldError(f"waypoint path needs ≥ 2 waypoints, got {len(self.waypoints)}")
        dims = {len(w) for w in self.waypoints}
        if len(dims) != 1:
            raise FieldError(f"waypoints have mixed dimensions {sorted(dims)}")

    @property
    def dimension(self) -> int:
        return len(self.waypoints[0])

    def at(self, k: float) -> FloatArray:
        pts = np.asarray(self.waypoints, float)
        if self.loop:
            pts = np.vstack([pts, pts[:1]])
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        s = k * self.speed
        if self.loop and cum[-1] > 0.0:
            s = s % cum[-1]
        s = min(max(s, 0.0), cum[-1])
        i = int(np.searchsorted(cum, s, side="right") - 1)
        i = min(i, len(seg) - 1)
        frac = 0.0 if seg[i] == 0.0 else (s - cum[i]) / seg[i]
        return np.asarray(pts[i] + frac * (pts[i + 1] - pts[i]), dtype=np.float64)


# ----------------------------------------------------------------------------- fields


class Field(Protocol):
    """A drifting field f_k: R^d → R with known minimiser."""

    dimension: int
    #: L of Assumption 2.
    lipschitz: float
    #: s of Assumption 3, None where no global PL constant is known.
    pl_constant: float | None

    def value(self, x: npt.ArrayLike, k: float) -> FloatArray:
        """f_k at points x, shape (n, d) → (n,)."""
        ...

    def gradient(self, x: npt.ArrayLike, k: float) -> FloatArray:
        """∇f_k at points x, shape (n, d) → (n, d)."""
        ...

    def minimiser(self, k: float) -> FloatArray:
        """x*_k, shape (d,)."""
        ...

    def min_value(self, k: float) -> float:
        """f*_k = f_k(x*_k)."""
        ...


def _points(x: npt.ArrayLike, d: int) -> FloatArray:
    return np.asarray(x, dtype=np.float64).reshape(-1, d)


class QuadraticField:
    """The paper's f_k(x) = xᵀQx + ζ_kᵀx, ζ_k = −2Q x*_k."""

    def __init__(self, q: npt.ArrayLike, path: Path) -> None:
        qm = np.asarray(q, dtype=np.float64)
        if qm.ndim != 2 or qm.shape[0] != qm.shape[1]:
            raise FieldError(f"Q must be square, got shape {qm.shape}")
        if qm.shape[0] != path.dimension:
            raise FieldError(f"Q is {qm.shape[0]}×{qm.shape[0]} but the path is in "
                             f"{path.dimension} dimensions")
        if not np.allclose(qm, qm.T, rtol=0.0, atol=1e-12):
            raise FieldError(f"Q must be symmetric, got {qm.tolist()}")
        eig = np.linalg.eigvalsh(qm)
        if eig[0] <= 0.0:
            raise FieldError(f"Q must be positive definite (PL needs Q ≻ 0); its smallest "
                             f"eigenvalue is {eig[0]:.6g}")
        self.q = qm
        self.path = path
        self.dimension = qm.shape[0]
        self.lipschitz = float(2.0 * eig[-1])
        self.pl_constant: float | None = float(2.0 * eig[0])
        #: Q's entries as floats, row by row, for :meth:`value`.
        self._q_terms = [(i, j, float(qm[i, j])) for i in range(self.dimension)
                         for j in range(self.dimension)]
        self._at: tuple[float, FloatArray, FloatArray, list[float]] | None = None

    def _terms(self, k: float) -> tuple[FloatArray, FloatArray, list[float]]:
        """x*_k and ζ_k (read-only arrays) and ζ_k as floats: the last k's are kept,
        because the field node evaluates f_k once per agent and then x*_k and f*_k."""
        if self._at is None or self._at[0] != k:
            xs = np.asarray(self.path.at(k), dtype=np.float64)
            z = np.asarray(-2.0 * self.q @ xs, dtype=np.float64)
            xs.flags.writeable = z.flags.writeable = False
            self._at = (k, xs, z, z.tolist())
        return self._at[1], self._at[2], self._at[3]

    def zeta(self, k: float) -> FloatArray:
        """The linear term ζ_k (read-only)."""
        return self._terms(k)[1]

    def value(self, x: npt.ArrayLike, k: float) -> FloatArray:
        """f_k at each point, as Σ_ij q_ij p_i p_j + Σ_i ζ_i p_i summed in this order, in
        floats for one point (the field node's case: 1.4 µs instead of 4.6 µs through
        numpy) and column by column for many: the same operations, so each point's value is
        the same to the bit either way."""
        _, _, zeta = self._terms(k)
        if isinstance(x, np.ndarray) and x.shape == (self.dimension,) and x.dtype == np.float64:
            p = x.tolist()
            quad = 0.0
            for i, j, q in self._q_terms:
                quad += q * p[i] * p[j]
            lin = 0.0
            for i, z in enumerate(zeta):
                lin += z * p[i]
            return np.array((quad + lin,))
        pts = _points(x, self.dimension)
        cols = [pts[:, i] for i in range(self.dimension)]
        total = np.zeros(pts.shape[0])
        for i, j, q in self._q_terms:
            total += q * cols[i] * cols[j]
        linear = np.zeros(pts.shape[0])
        for i, z in enumerate(zeta):
            linear += z * cols[i]
        return np.asarray(total + linear)

    def gradient(self, x: npt.ArrayLike, k: float) -> FloatArray:
        p = _points(x, self.dimension)
        return np.asarray(2.0 * p @ self.q + self.zeta(k))

    def minimiser(self, k: float) -> FloatArray:
        return self._terms(k)[0].copy()

    def min_value(self, k: float) -> float:
        xs = self._terms(k)[0]
        return float(-xs @ self.q @ xs)


class SinusoidalPLField:
    """f_k(x) = scale · Σ_c (z_c² + 3 sin² z_c), z = x − x*_k: non-convex but PL."""

    def __init__(self, path: Path, scale: float = 1.0) -> None:
        if not scale > 0.0:
            raise FieldError(f"sinusoidal field scale must be > 0, got {scale}")
        self.path = path
        self.scale = scale
        self.dimension = path.dimension
        # f'' = 2 + 6 cos 2z ∈ [−4, 8]; PL: ½ f'² ≥ μ (f − f*) with μ = 1/32 (Karimi et al.)
        # is s = 1/32 in the paper's form ‖∇f‖² ≥ 2s(f − f*).
        self.lipschitz = 8.0 * scale
        self.pl_constant: float | None = scale / 32.0

    def value(self, x: npt.ArrayLike, k: float) -> FloatArray:
        z = _points(x, self.dimension) - self.path.at(k)
        return np.asarray(self.scale * np.sum(z * z + 3.0 * np.sin(z) ** 2, axis=1))

    def gradient(self, x: npt.ArrayLike, k: float) -> FloatArray:
        z = _points(x, self.dimension) - self.path.at(k)
        return np.asarray(self.scale * (2.0 * z + 3.0 * np.sin(2.0 * z)))

    def minimiser(self, k: float) -> FloatArray:
        return self.path.at(k)

    def min_value(self, k: float) -> float:
        return 0.0


class PlumeField:
    """f_k(x) = κ‖z‖² − A exp(−½ zᵀΣ⁻¹z), z = x − x*_k, Σ stretched along the motion."""

    def __init__(
        self,
        path: Path,
        amplitude: float = 100.0,
        width_along: float = 6.0,
        width_across: float = 3.0,
        background: float = 0.05,
    ) -> None:
        for name, v in (("amplitude", amplitude), ("width_along", width_along),
                        ("width_across", width_across)):
            if not v > 0.0:
                raise FieldError(f"plume {name} must be > 0, got {v}")
        if background < 0.0:
            raise FieldError(f"plume background must be ≥ 0, got {background}")
        self.path = path
        self.dimension = path.dimension
        self.amplitude = amplitude
        self.width_along = width_along
        self.width_across = width_across
        self.background = background
        self.lipschitz = 2.0 * background + amplitude / min(width_along, width_across) ** 2
        self.pl_constant: float | None = None

    def _inv_cov(self, k: float) -> FloatArray:
        d = self.dimension
        h = 1e-3
        v = self.path.at(k + h) - self.path.at(k - h)
        nv = np.linalg.norm(v)
        e = v / nv if nv > 0.0 else np.eye(d)[0]
        proj = np.outer(e, e)
        return np.asarray(proj / self.width_along**2 + (np.eye(d) - proj) / self.width_across**2)

    def value(self, x: npt.ArrayLike, k: float) -> FloatArray:
        z = _points(x, self.dimension) - self.path.at(k)
        m = self._inv_cov(k)
        quad = np.einsum("ni,ij,nj->n", z, m, z)
        return np.asarray(
            self.background * np.sum(z * z, axis=1) - self.amplitude * np.exp(-0.5 * quad)
        )

    def gradient(self, x: npt.ArrayLike, k: float) -> FloatArray:
        z = _points(x, self.dimension) - self.path.at(k)
        m = self._inv_cov(k)
        quad = np.einsum("ni,ij,nj->n", z, m, z)
        return np.asarray(
            2.0 * self.background * z
            + self.amplitude * np.exp(-0.5 * quad)[:, None] * (z @ m)
        )

    def minimiser(self, k: float) -> FloatArray:
        return self.path.at(k)

    def min_value(self, k: float) -> float:
        return -self.amplitude
