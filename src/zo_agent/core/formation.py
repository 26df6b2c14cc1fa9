"""Formation potential φ^i, its gradient, and the weight λ and step α of Theorem 2.

Paper: "Optimization with Zeroth-Order Oracles in Formation", Section IV and eq.
(formationPotential). Everything here is computed from what agent i may know: its own
position, its neighbours' positions with the desired displacements c_ij, and the
relative positions of the agents its range sensor sees (neighbours or not).

Attraction (numerator of eq. formationPotential)::

    γ_i = Σ_{j∈N_i} ‖x_i − x_j − c_ij‖²

Collision term. The paper's literal form φ_i = γ_i / e^{β} with β ∈ [0, 1] raises φ by
at most a factor e near a collision and does not keep agents apart
(README, "Where the paper cannot be implemented as written", item 1); it is available
as ``kind="exponential"`` for comparison. ``kind="barrier"`` is the ratio

    φ_i = (γ_i + ρ) / β_i − ρ,     β_i = Π_{k sensed} b(‖x_i − x_k‖),

with b the cubic smooth step, 0 at ``r_safe`` and 1 from ``r_safe + margin`` on, and
ρ > 0 (``offset``). Away from others φ_i = γ_i; φ_i → ∞ as any sensed agent nears
``r_safe``. The product runs over every agent within the sensing radius, because a
barrier over neighbours only lets non-neighbours collide or stall. The default,
``kind="additive"``, is the same barrier as a sum of pairwise terms,

    φ_i = γ_i + ρ Σ_{k sensed} (1/b(‖x_i − x_k‖) − 1),

whose gradients sum to zero over the group (the pair terms are symmetric), so forming
does not move the group; the ratio's do not, and a crowded start drifts while it forms.

Gradient. The step uses ∇_{x_i} φ^i, the gradient of agent i's own potential with
respect to its own position: the only one agent i can compute from one-hop data. For
the attraction part with c_ji = −c_ij it is half of ∂/∂x_i of the global Σ_j φ^j, and
the stacked map x ↦ (∇_{x_i} φ^i)_i has Jacobian 2·(graph Laplacian ⊗ I), hence
L_φ = 2 λ_max(graph Laplacian) (:func:`laplacian_lipschitz`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
PotentialKind = Literal["barrier", "additive", "exponential"]
POTENTIAL_KINDS = ("barrier", "additive", "exponential")
#: Rules for λ: the paper's eq. (lambdaDetermination), or σ(Φ)/σ(φ) alone.
WEIGHT_RULES = ("paper", "potential")

#: Defaults: the settings that reproduced the paper's claims.
DEFAULT_R_SAFE = 1.0
DEFAULT_MARGIN = 1.5
DEFAULT_OFFSET = 1.0
DEFAULT_LAMBDA0 = 1.0
DEFAULT_PHI_BOUND = 1.0
DEFAULT_C = 100.0


@dataclass(frozen=True)
class PotentialParams:
    """Parameters of φ^i.

    Attributes:
        kind: ``"additive"`` (default: a barrier as a sum of pairwise terms, whose
            gradients sum to zero), ``"barrier"`` (the same barrier as a ratio) or
            ``"exponential"`` (the paper's literal γ/e^β, for comparison).
        r_safe: Safety distance: the barrier is infinite there.
        margin: The barrier is inactive beyond ``r_safe + margin``.
        offset: ρ in (γ + ρ)/β − ρ; makes the barrier act even when γ = 0.
    """

    kind: PotentialKind = "additive"
    r_safe: float = DEFAULT_R_SAFE
    margin: float = DEFAULT_MARGIN
    offset: float = DEFAULT_OFFSET

    def __post_init__(self) -> None:
        if self.kind not in POTENTIAL_KINDS:
            raise ValueError(f"potential kind {self.kind!r} is not one of {POTENTIAL_KINDS}")
        for name in ("r_safe", "margin", "offset"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"potential {name} must be finite and > 0, got {value!r}")


@dataclass(frozen=True)
class Potential:
    """φ^i and ∇_{x_i} φ^i at one configuration.

    Attributes:
        value: φ^i ≥ 0, ``inf`` when a sensed agent is within ``r_safe`` (barrier).
        gradient: ∇_{x_i} φ^i, shape (d,), always finite. Inside ``r_safe`` (either
            kind) it is the sum of unit vectors towards the violating agents, so that
            −∇φ points away: the escape direction :func:`zo_agent.core.step.agent_step` takes.
        gamma: The attraction term γ_i.
        beta: The collision term β_i ∈ [0, 1].
        nearest: Distance to the nearest sensed agent (``inf`` if none).
    """

    value: float
    gradient: FloatArray
    gamma: float
    beta: float
    nearest: float


def smooth_step(r: FloatArray, r_safe: float, margin: float) -> tuple[FloatArray, FloatArray]:
    """Cubic smooth step b(r) and its derivative db/dr.

    Args:
        r: Distances, shape (k,).
        r_safe: b = 0 for r ≤ r_safe.
        margin: b = 1 for r ≥ r_safe + margin.

    Returns:
        (b, db/dr), each shape (k,).
    """
    t = np.clip((r - r_safe) / margin, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t), 6.0 * t * (1.0 - t) / margin


def formation_potential(
    x_i: npt.ArrayLike,
    x_nb: npt.ArrayLike,
    c_nb: npt.ArrayLike,
    sensed_rel: npt.ArrayLike,
    params: PotentialParams = PotentialParams(),
) -> Potential:
    """φ^i and ∇_{x_i} φ^i (module docstring gives the formulas).

    Args:
        x_i: Own position, shape (d,).
        x_nb: Neighbour positions x_j, shape (m, d); rows with non-finite entries are
            left out of γ (that neighbour is not heard).
        c_nb: Desired displacements c_ij (x_i − x_j at the desired formation), (m, d).
        sensed_rel: Positions of the sensed agents relative to agent i, x_k − x_i,
            shape (s, d); non-finite rows are ignored.
        params: See :class:`PotentialParams`.

    Returns:
        A :class:`Potential`.
    """
    xi = np.asarray(x_i, dtype=np.float64).reshape(-1)
    d = xi.shape[0]
    xn = np.asarray(x_nb, dtype=np.float64).reshape(-1, d)
    cn = np.asarray(c_nb, dtype=np.float64).reshape(-1, d)
    rel = np.asarray(sensed_rel, dtype=np.float64).reshape(-1, d)

    heard = np.all(np.isfinite(xn), axis=1) & np.all(np.isfinite(cn), axis=1)
    err = xi - xn[heard] - cn[heard]
    gamma = float(np.sum(err * err))
    grad_gamma = 2.0 * np.sum(err, axis=0)

    rel = rel[np.all(np.isfinite(rel), axis=1)]
    r = np.linalg.norm(rel, axis=1)
    nearest = float(np.min(r)) if r.size else math.inf
    inside = r <= params.r_safe
    escape = _escape(rel[inside], r[inside], grad_gamma, params) if np.any(inside) else None
    if escape is not None and params.kind in ("barrier", "additive"):
        return Potential(math.inf, escape, gamma, 0.0, nearest)
    b, db = smooth_step(r, params.r_safe, params.margin)
    # In log space: a product of many factors just above r_safe underflows (11 agents one
    # ulp outside r_safe make β = 0 and φ = 0/0), their logarithms do not.
    active = db > 0.0  # r_safe < r < r_safe + margin, where 0 < b < 1
    log_beta = float(np.sum(np.log(b[active])))
    beta = math.exp(log_beta)  # may underflow to 0; only reported
    # ∇_{x_i} r_k = (x_i − x_k)/r_k = −rel_k/r_k; ∇ log β = Σ_k b'_k/b_k ∇r_k.
    unit_away = -rel / np.maximum(r, 1e-300)[:, None]
    dlog_beta = np.sum((db[active] / b[active])[:, None] * unit_away[active], axis=0)
    if params.kind == "additive":
        return _additive(gamma, grad_gamma, b[active], db[active], unit_away[active], params,
                         beta, nearest)
    if params.kind == "exponential":
        # Paper's literal eq. (formationPotential): γ / e^β.
        scale = math.exp(-beta)
        value = gamma * scale
        grad_e = scale * (grad_gamma - gamma * beta * dlog_beta) if escape is None else escape
        return Potential(value, grad_e, gamma, beta, nearest)
    return _ratio(gamma, grad_gamma, log_beta, dlog_beta, params.offset, beta, nearest)


def _escape(rel: FloatArray, r: FloatArray, grad_gamma: FloatArray,
            params: PotentialParams) -> FloatArray:
    """∇φ inside r_safe: the sum of unit vectors towards the violators (relative positions
    ``rel`` at distances ``r``), so that −∇φ points away from them."""
    towards = rel / np.maximum(r, 1e-300)[:, None]
    grad = np.sum(towards, axis=0)
    # A violator at i's very position gives no direction, and both agents see the same
    # data but for their own neighbours: each takes its own formation direction ∇γ_i
    # (different slots, different directions), so that coincident agents separate,
    # deterministically and identically in the nodes and the simulator.
    coincident = int(np.count_nonzero(r <= COINCIDENT * params.r_safe))
    if coincident:
        grad = grad + coincident * _tie_break(grad_gamma)
    if not np.any(grad):  # symmetric violators and no pull: any fixed direction
        grad = np.zeros(rel.shape[1])
        grad[0] = 1.0
    return np.asarray(grad)


def _ratio(gamma: float, grad_gamma: FloatArray, log_beta: float, dlog_beta: FloatArray,
           rho: float, beta: float, nearest: float) -> Potential:
    """The ratio barrier outside r_safe: φ = (γ + ρ)/β − ρ and
    ∇φ = (∇γ − (γ + ρ) ∇log β)/β, with 1/β = exp(−log β)."""
    pull = np.where(dlog_beta == 0.0, 0.0, (gamma + rho) * dlog_beta)  # no inf · 0
    direction = grad_gamma - pull
    if -log_beta < MAX_LOG and math.isfinite(gamma):
        inv_beta = math.exp(-log_beta)
        value = (gamma + rho) * inv_beta - rho
        grad = inv_beta * direction
        if math.isfinite(value) and np.all(np.isfinite(grad)):
            return Potential(max(value, 0.0), grad, gamma, beta, nearest)
    # Beyond floating point (so close to r_safe, or γ so large, that φ or ∇φ overflow):
    # φ = ∞ as at the safety distance, and ∇φ of unit length in its own direction.
    return Potential(math.inf, unit_vector(direction), gamma, beta, nearest)


def _additive(gamma: float, grad_gamma: FloatArray, b: FloatArray, db: FloatArray,
              unit_away: FloatArray, params: PotentialParams, beta: float,
              nearest: float) -> Potential:
    """φ_i = γ_i + ρ Σ_k (1/b_k − 1): the barrier as a sum of pairwise terms.

    ∇_{x_i} φ_i = ∇γ_i − ρ Σ_k (b'_k / b_k²) (x_i − x_k)/r_k. Each pair's term is the same
    function of the same distance for both agents, with opposite gradients, and Σ_i ∇γ_i = 0
    since c_ji = −c_ij: so Σ_i ∇_{x_i} φ_i = 0 for agents that sense each other, and forming
    (λ = 0, equal α) does not move the group's centroid, unlike the ratio barrier, whose
    1/β_i weights differ from agent to agent.
    """
    rho = params.offset
    value = gamma + rho * float(np.sum(1.0 / b - 1.0))
    grad = grad_gamma - rho * np.sum((db / (b * b))[:, None] * unit_away, axis=0)
    if math.isfinite(value) and np.all(np.isfinite(grad)):
        return Potential(max(value, 0.0), grad, gamma, beta, nearest)
    return Potential(math.inf, unit_vector(grad), gamma, beta, nearest)


#: Violators closer than this fraction of r_safe count as at agent i's own position.
COINCIDENT = 1e-9


def _tie_break(grad_gamma: FloatArray) -> FloatArray:
    """The direction a coincident pair separates along: i's own ∇γ_i (unit), e_1 if 0."""
    u = unit_vector(grad_gamma)
    if not np.any(u):
        u = np.zeros_like(u)
        u[0] = 1.0
    return u


#: exp(x) overflows a double from about x = 709.8.
MAX_LOG = 700.0


def unit_vector(v: FloatArray) -> FloatArray:
    """v / ‖v‖ without overflow (infinite components give their signs); 0 stays 0."""
    v = np.asarray(v, dtype=np.float64)
    if np.any(np.isinf(v)):
        v = np.where(np.isinf(v), np.sign(v), 0.0)
    v = np.nan_to_num(v, nan=0.0)
    big = float(np.max(np.abs(v))) if v.size else 0.0
    if big == 0.0:
        return np.zeros_like(v)
    w = v / big
    return np.asarray(w / np.linalg.norm(w), dtype=np.float64)


Sigma = Callable[[float], float]


def sigma_square(z: float) -> float:
    """σ(z) = z², the class-K function of the paper's simulations."""
    return z * z


def sigma_identity(z: float) -> float:
    """σ(z) = z."""
    return z


SIGMAS: dict[str, Sigma] = {"square": sigma_square, "identity": sigma_identity}


def formation_weight(
    grad_est: FloatArray,
    grad_phi: FloatArray,
    phi: float,
    *,
    lambda0: float = DEFAULT_LAMBDA0,
    phi_bound: float = DEFAULT_PHI_BOUND,
    sigma: Sigma = sigma_square,
    estimate_ok: bool = True,
    rule: str = "paper",
) -> float:
    """λ^i_k of eq. (lambdaDetermination), capped at λ0 instead of 1 (README, item 5).

    ``rule="potential"`` drops the gradient ratio: λ = min(λ0, σ(Φ)/σ(φ)), so a formed
    group (φ ≤ Φ) follows Λ fully and the formation term takes over only as φ grows past
    Φ. The paper's ratio ‖∇φ‖/‖Λ − ∇φ‖ is tiny for a formed group far from the source
    (‖∇φ‖ small, ‖Λ‖ large), and such a group crawls (docs/robustness.md).

    λ = min(λ0, ‖∇φ‖ / ‖Λ − ∇φ‖ · σ(Φ) / σ(φ)), with the undefined cases set so:

    * estimate not usable (fewer than d directions) or φ = ∞: λ = 0 (formation only);
    * φ = 0 (σ(φ) = 0) or Λ = ∇φ (then p = ∇φ whatever λ is): λ = λ0.

    Args:
        grad_est: Λ, shape (d,).
        grad_phi: ∇_{x_i} φ^i, shape (d,).
        phi: φ^i.
        lambda0: Nominal weight λ0 ∈ [0, 1].
        phi_bound: Φ^i > 0.
        sigma: Class-K function σ.
        estimate_ok: False when Λ has status DEGENERATE or INVALID_SELF.

    Returns:
        λ ∈ [0, λ0].
    """
    if not estimate_ok or not math.isfinite(phi):
        return 0.0
    sig_phi = sigma(phi)
    if rule == "potential":
        return lambda0 if sig_phi <= 0.0 else min(lambda0, sigma(phi_bound) / sig_phi)
    gap = scaled_norm(grad_est - grad_phi)
    if sig_phi <= 0.0 or gap <= 0.0:
        return lambda0
    ratio = scaled_norm(grad_phi) / gap * (sigma(phi_bound) / sig_phi)
    if not math.isfinite(ratio):
        return lambda0
    return min(lambda0, max(ratio, 0.0))


def step_size(
    grad_est: FloatArray,
    grad_phi: FloatArray,
    phi: float,
    *,
    lipschitz: float,
    lipschitz_phi: float,
    c: float = DEFAULT_C,
    phi_bound: float = DEFAULT_PHI_BOUND,
    estimate_ok: bool = True,
) -> float:
    """α^i_k: the upper end of Theorem 2's interval (eq. alpha_i), as README item 6.

    α = min(1/L_φ, 1/L), and also ≤ ᾱ = 2c / ‖Λ − ∇φ‖² while φ ≤ Φ. Applying ᾱ at all
    times freezes the formation phase far from the source (‖Λ‖ is 50–700 there), and
    the proof of Theorem 2 uses it only when φ^i ≤ Φ^i. With a degenerate estimate Λ
    is meaningless and ᾱ is not applied.

    Args:
        grad_est: Λ, shape (d,).
        grad_phi: ∇_{x_i} φ^i, shape (d,).
        phi: φ^i.
        lipschitz: L of f_k.
        lipschitz_phi: L_φ of the formation gradient.
        c: The constant c of Theorem 2.
        phi_bound: Φ^i.
        estimate_ok: Whether Λ is usable.

    Returns:
        α > 0 (at least the smallest normal double).
    """
    alpha = min(1.0 / lipschitz_phi, 1.0 / lipschitz)
    if estimate_ok and phi <= phi_bound:
        gap = scaled_norm(grad_est - grad_phi)
        if gap > 0.0:
            # (√(2c)/gap)² rather than 2c/gap²: gap² overflows from gap ≈ 1e154 on; and as
            # r · r, which is inf for a tiny gap where r ** 2 raises OverflowError.
            ratio = math.sqrt(2.0 * c) / gap
            alpha = min(alpha, ratio * ratio)
    # Never 0 while the agent can move: below the smallest normal double Theorem 2's bound
    # is not representable, and the step is that small anyway.
    return max(alpha, TINY)


TINY = float(np.finfo(np.float64).tiny)


def scaled_norm(v: FloatArray) -> float:
    """‖v‖ without overflow for components up to the largest double (inf stays inf)."""
    v = np.asarray(v, dtype=np.float64)
    big = float(np.max(np.abs(v))) if v.size else 0.0
    if big == 0.0 or not math.isfinite(big):
        return big
    return big * float(np.linalg.norm(v / big))


def laplacian_lipschitz(neighbours: list[list[int]]) -> float:
    """L_φ = 2 λ_max of the graph Laplacian (see the module docstring).

    Args:
        neighbours: neighbours[i] lists agent i's neighbours (undirected graph).

    Returns:
        2 λ_max(Laplacian).
    """
    n = len(neighbours)
    lap = np.zeros((n, n))
    for i, nb in enumerate(neighbours):
        for j in nb:
            lap[i, j] = -1.0
        lap[i, i] = float(len(nb))
    return float(2.0 * np.max(np.linalg.eigvalsh(lap)))
