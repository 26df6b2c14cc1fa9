"""Per-step certificates: the recursive bound of eq. (recursive) and Prop. 1's neighbourhood.

Paper: Appendix, proof of Proposition 1. With p = ∇f_k(x_k) + e, ‖e‖ ≤ δ̄_k and a step
α ≤ 1/L, the proof gives eq. (recursive)::

    f_{k+1}(x_{k+1}) − f*_{k+1} ≤ (1 − sα)(f_k(x_k) − f*_k) + η0 + η* + (α/2) δ̄_k²

Corrections (README, item 7):

* δ̄_k is the computable δ_k + (1 − λ)‖Λ − ∇φ‖, not δ + γ + L_φρ of eq. (deltaBarDef).
* Assumption 4 fails for the paper's own field (Δζᵀx is unbounded in x), so η0 and η*
  are evaluated per step along the trajectory:
  η0_k = |f_{k+1}(x_{k+1}) − f_k(x_{k+1})|, η*_k = |f*_k − f*_{k+1}|.
* α is the step actually applied (after the cap), which is still in (0, 1/L].
* Prop. 1 uses the quadratic-growth inequality the wrong way round; from PL,
  f − f* ≥ (s/2)‖x − x̄‖² (quadratic growth), so the neighbourhood on the squared
  distance is M = 2(η0 + η*)/(s²α) + δ̄²/s², four times the paper's.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def delta_bar(delta: float, lam: float, grad_est: FloatArray, grad_phi: FloatArray) -> float:
    """δ̄_k = δ_k + (1 − λ)‖Λ − ∇φ‖, a bound on ‖p_k − ∇f_k(x_k)‖.

    Args:
        delta: δ_k, a bound on ‖Λ − ∇f‖.
        lam: λ_k.
        grad_est: Λ, shape (d,).
        grad_phi: ∇φ, shape (d,).

    Returns:
        δ̄_k.
    """
    return float(delta + (1.0 - lam) * np.linalg.norm(grad_est - grad_phi))


def recursive_bound(
    e0: float | FloatArray,
    alpha: npt.ArrayLike,
    pl_constant: float,
    eta0: npt.ArrayLike,
    eta_star: npt.ArrayLike,
    delta_bar_k: npt.ArrayLike,
    restart: npt.ArrayLike | None = None,
) -> FloatArray:
    """Iterate eq. (recursive) from the initial error.

    One uncertified step (δ̄_k = ∞: fewer than d usable directions) makes B_{k+1} = ∞, and
    the recursion would stay ∞ for the rest of the run. With ``restart`` (the errors
    e_k = f_k(x_k) − f*_k, the quantity B_0 starts from) it starts again: B_k stays ∞ at the
    uncertified iteration, and the next step is iterated from e_k instead of B_k, exactly
    as the first step is from e_0.

    Args:
        e0: f_0(x_0) − f*_0, scalar or shape (n,) for n agents.
        alpha: Applied step α_k, shape (K,) or (K, n).
        pl_constant: s of Assumption 3.
        eta0: η0_k, shape (K,) or (K, n).
        eta_star: η*_k, shape (K,) (the same for every agent) or broadcastable.
        delta_bar_k: δ̄_k, shape (K,) or (K, n).
        restart: e_k, shape (K + 1,) or (K + 1, n); None keeps ∞ once reached.

    Returns:
        B with B_0 = e0 and B_{k+1} = (1 − sα_k)B_k + η0_k + η*_k + (α_k/2)δ̄_k²,
        shape (K + 1,) or (K + 1, n).
    """
    a = np.asarray(alpha, dtype=np.float64)
    k_steps = a.shape[0]
    shape = np.broadcast_shapes(a.shape, np.shape(eta0), np.shape(delta_bar_k))
    e0_arr = np.asarray(e0, dtype=np.float64)
    eta_s = np.asarray(eta_star, dtype=np.float64)
    if eta_s.ndim == 1 and len(shape) == 2:
        eta_s = eta_s[:, None]
    a = np.broadcast_to(a, shape)
    gain = 1.0 - pl_constant * a
    drive = np.broadcast_to(
        np.asarray(eta0) + eta_s + 0.5 * a * np.asarray(delta_bar_k) ** 2, shape
    )
    out = np.empty((k_steps + 1, *shape[1:]))
    out[0] = e0_arr
    again = None if restart is None else np.broadcast_to(
        np.asarray(restart, dtype=np.float64), (k_steps + 1, *shape[1:]))
    with np.errstate(invalid="ignore", over="ignore"):
        for k in range(k_steps):
            start = out[k]
            if again is not None:
                start = np.where(np.isfinite(start), start, again[k])
            out[k + 1] = gain[k] * start + drive[k]
    return out


def neighbourhood_radius_sq(
    eta0: float, eta_star: float, pl_constant: float, alpha: float, delta_bar_: float
) -> float:
    """Prop. 1's neighbourhood on ‖x − x̄‖², with the corrected constant.

    M = 2(η0 + η*)/(s²α) + δ̄²/s²  (four times the paper's M).

    Args:
        eta0: Bound on |f_{k+1}(x) − f_k(x)| along the trajectory.
        eta_star: Bound on |f*_k − f*_{k+1}|.
        pl_constant: s.
        alpha: Step size α ≤ 1/L with |1 − αs| < 1.
        delta_bar_: δ̄.

    Returns:
        M.
    """
    s2 = pl_constant * pl_constant
    return 2.0 * (eta0 + eta_star) / (s2 * alpha) + delta_bar_**2 / s2
