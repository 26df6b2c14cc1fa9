"""One agent's complete step: Λ, φ, λ, α, the step cap, p and u = −α p.

This is the single function both the rclpy agent node and the reference simulator
call, so that the distributed run and the simulation agree number for number.

Step cap. Each step is at most ``step_fraction · (min(nearest, R_s) − r_safe)``, where
``nearest`` is the distance to the nearest sensed agent and R_s the sensing radius.
Two agents that both obey it cannot cross the safety distance in one step: sensed
ones close at most 2 · 0.45 = 0.9 of their free gap, and unsensed ones (farther than
R_s) end at least R_s − 0.9 (R_s − r_safe) > r_safe apart. Within ``r_safe`` (from a
bad start, a stale pose, or when λ ≡ 1 squeezes two agents onto the safety distance
and rounding lands exactly on it) the agent takes λ = 0 and steps away from the
violators along −∇φ, by at most ``step_fraction · r_safe`` and by the same cap as
above computed from the agents beyond r_safe, so an escape never pushes it into a
third agent.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from zo_agent.core import scalar
from zo_agent.core.certificates import delta_bar
from zo_agent.core.estimator import (
    DEFAULT_COND_LIMIT,
    DEFAULT_MIN_DISTANCE,
    EstimateStatus,
    GradientEstimate,
    estimate_gradient,
    slab_bound,
)
from zo_agent.core.formation import (
    DEFAULT_C,
    DEFAULT_LAMBDA0,
    DEFAULT_PHI_BOUND,
    SIGMAS,
    PotentialParams,
    formation_potential,
    formation_weight,
    scaled_norm,
    step_size,
)
from zo_agent.core.params import (
    DEFAULT_SENSING_RADIUS,
    DEFAULT_STEP_FRACTION,
    PARAMETERS,
    Value,
    attribute,
)

FloatArray = npt.NDArray[np.float64]



@dataclass(frozen=True)
class AgentParams:
    """Every constant one agent needs (the agent node's ROS parameters).

    Attributes:
        lipschitz: L of ∇f_k (Assumption 2).
        lipschitz_phi: L_φ of the formation gradient.
        lambda0: Nominal weight λ0.
        phi_bound: Φ^i.
        sigma: Name of σ in :data:`zo_agent.core.formation.SIGMAS`.
        c: Theorem 2's constant c.
        potential: φ^i's parameters.
        sensing_radius: R_s: the range sensor reports agents within it.
        step_fraction: Step cap fraction; 0 disables the cap.
        formation: False runs λ ≡ 1 (no formation control, the paper's comparison).
        weight: The rule for λ (:data:`zo_agent.core.formation.WEIGHT_RULES`).
        min_distance: Coincidence threshold for Λ.
        cond_limit: Condition limit for Λ.
    """

    lipschitz: float
    lipschitz_phi: float
    lambda0: float = DEFAULT_LAMBDA0
    phi_bound: float = DEFAULT_PHI_BOUND
    sigma: str = "square"
    c: float = DEFAULT_C
    potential: PotentialParams = field(default_factory=PotentialParams)
    sensing_radius: float = DEFAULT_SENSING_RADIUS
    step_fraction: float = DEFAULT_STEP_FRACTION
    formation: bool = True
    weight: str = "paper"
    min_distance: float = DEFAULT_MIN_DISTANCE
    cond_limit: float = DEFAULT_COND_LIMIT

    def __post_init__(self) -> None:
        for p in PARAMETERS:  # the ranges of zo_agent.core.params, the one table
            p.check(attribute(self, p.attr))
        if self.sensing_radius <= self.potential.r_safe:
            raise ValueError(
                f"sensing_radius {self.sensing_radius!r} must exceed r_safe "
                f"{self.potential.r_safe!r}"
            )

    @classmethod
    def from_values(cls, values: Mapping[str, object]) -> AgentParams:
        """The constants from a value for every parameter of the table, by name (a node's
        ROS parameters, a parameters file).

        Raises:
            ValueError: Naming a missing or unknown parameter, or a bad value.
        """
        names = [p.name for p in PARAMETERS]
        unknown = sorted(set(values) - set(names))
        missing = [n for n in names if n not in values]
        if unknown or missing:
            raise ValueError(f"agent parameters: unknown {unknown}, missing {missing}")
        top: dict[str, object] = {}
        pot: dict[str, object] = {}
        for p in PARAMETERS:
            value = p.check(values[p.name])
            if p.attr.startswith("potential."):
                pot[p.attr.removeprefix("potential.")] = value
            else:
                top[p.attr] = value
        return cls(potential=PotentialParams(**pot), **top)  # type: ignore[arg-type]

    def values(self) -> dict[str, Value]:
        """Every parameter's value by name: the inverse of :meth:`from_values`."""
        return {p.name: attribute(self, p.attr) for p in PARAMETERS}


class StepResult(NamedTuple):
    """Everything one agent computes at one iteration (its telemetry).

    A named tuple, immutable as the frozen dataclass it was, but made in 0.8 µs instead
    of 4 µs: each agent makes one per iteration, on its critical path.

    Attributes:
        u: The command u_k^i = −α_eff p, shape (d,).
        grad_est: Λ, shape (d,).
        grad_phi: ∇_{x_i} φ^i, shape (d,).
        p: Step direction λΛ + (1 − λ)∇φ, eq. (stepDirection), shape (d,).
        lam: λ^i_k.
        alpha: α^i_k before the cap.
        alpha_eff: The α actually applied (≤ alpha): ‖u‖ = alpha_eff ‖p‖.
        phi: φ^i.
        delta: Certified bound on ‖Λ − ∇f‖ (slab bound; inf when not certifiable).
        delta_bar: δ̄_k = δ_k + (1 − λ)‖Λ − ∇φ‖, bound on ‖p − ∇f‖.
        status: :class:`EstimateStatus` of Λ.
        n_used: Neighbours that entered Λ.
    """

    u: FloatArray
    grad_est: FloatArray
    grad_phi: FloatArray
    p: FloatArray
    lam: float
    alpha: float
    alpha_eff: float
    phi: float
    delta: float
    delta_bar: float
    status: EstimateStatus
    n_used: int


#: An estimator maps (x_i, y_i, x_nb, y_nb) to a GradientEstimate. The default is Λ;
#: the comparison methods (exact gradient, two-point, centralised) pass their own.
Estimator = Callable[[FloatArray, float, FloatArray, FloatArray], GradientEstimate]


def step_cap(distances: npt.ArrayLike, params: AgentParams) -> float:
    """Largest allowed ‖u‖ given the sensed distances (module docstring).

    Args:
        distances: Distances to the sensed agents, shape (s,).
        params: The agent's constants.

    Returns:
        ``step_fraction · (min(nearest free, R_s) − r_safe)``, where "free" are the
        sensed agents beyond r_safe; when some are within r_safe (escape) at most
        ``step_fraction · r_safe``; ``inf`` when the cap is disabled.
    """
    if params.step_fraction == 0.0:
        return math.inf
    r = np.asarray(distances, dtype=np.float64).reshape(-1)
    r = r[np.isfinite(r)]
    r_safe = params.potential.r_safe
    free = r[r > r_safe]
    nearest_free = float(np.min(free)) if free.size else math.inf
    cap = params.step_fraction * (min(nearest_free, params.sensing_radius) - r_safe)
    if np.any(r <= r_safe):
        cap = min(cap, params.step_fraction * r_safe)
    return cap


#: Real time: each step is capped at this share of the lockstep's cap. A command's window
#: may overlap the previous one's, and the relative positions it was computed from are
#: about a window old, so within one window an agent may carry out two steps and each of a
#: pair closes their gap by at most 2 · 0.5 · 0.45 = 0.45 of it: 0.9 together, as in
#: lockstep. Inputs older than one window void this argument (the report shows their ages).
REALTIME_CAP_SHARE = 0.5


def realtime_params(params: AgentParams) -> AgentParams:
    """The constants a real-time agent steps with: the step cap scaled by
    :data:`REALTIME_CAP_SHARE` (the hub and the bag reader accept the lockstep's)."""
    return dataclasses.replace(params, step_fraction=params.step_fraction * REALTIME_CAP_SHARE)


def accepted_step(params: AgentParams) -> float:
    """The longest step an agent with these constants can take, with room for rounding:
    the cap with no sensed agent, step_fraction · (R_s − r_safe) (``inf`` when the cap is
    off). The hub refuses longer commands; reading a bag applies the same limit."""
    if params.step_fraction == 0.0:
        return math.inf
    return params.step_fraction * (params.sensing_radius - params.potential.r_safe) * (1 + 1e-9)


def agent_step(
    x_i: npt.ArrayLike,
    y_i: float,
    x_nb: npt.ArrayLike,
    y_nb: npt.ArrayLike,
    c_nb: npt.ArrayLike,
    sensed_rel: npt.ArrayLike,
    params: AgentParams,
    *,
    estimator: Estimator | None = None,
    certify: bool = True,
) -> StepResult:
    """Agent i's step at iteration k: steps (i)–(iv) of Section IV.

    Args:
        x_i: Own position, shape (d,).
        y_i: Own reading f_k(x_i).
        x_nb: Neighbour positions, shape (m, d), in the order of ``c_nb``.
        y_nb: Neighbour readings, shape (m,).
        c_nb: Desired displacements c_ij, shape (m, d).
        sensed_rel: Range sensor: positions of agents within R_s relative to x_i, (s, d).
        params: The agent's constants.
        estimator: Replaces Λ (comparison methods); default eq. (gradientEstimate).
        certify: Compute δ with :func:`slab_bound` when the estimator gives none;
            False leaves δ = δ̄ = inf (cheaper, for runs that need no certificate).

    Returns:
        A :class:`StepResult` whose arrays are all finite.
    """
    return _step(x_i, y_i, x_nb, y_nb, c_nb, sensed_rel, params, estimator, certify,
                 compiled=True)


def reference_step(x_i: npt.ArrayLike, y_i: float, x_nb: npt.ArrayLike, y_nb: npt.ArrayLike,
                   c_nb: npt.ArrayLike, sensed_rel: npt.ArrayLike, params: AgentParams, *,
                   estimator: Estimator | None = None, certify: bool = True) -> StepResult:
    """:func:`agent_step` in numpy for every input and dimension: the reference the
    float path (:mod:`zo_agent.core.scalar`) is tested against, and the path it hands
    anything out of the ordinary to."""
    return _step(x_i, y_i, x_nb, y_nb, c_nb, sensed_rel, params, estimator, certify,
                 compiled=False)


def _step(x_i: npt.ArrayLike, y_i: float, x_nb: npt.ArrayLike, y_nb: npt.ArrayLike,
          c_nb: npt.ArrayLike, sensed_rel: npt.ArrayLike, params: AgentParams,
          estimator: Estimator | None, certify: bool, *, compiled: bool) -> StepResult:
    """:func:`agent_step` (``compiled``: the float path first) or :func:`reference_step`."""
    estimate = None
    if estimator is not None:
        # Asked once, before either path: a comparison method's estimator may draw from a
        # generator (two-point), and the numpy path must not ask it a second time.
        xi = np.asarray(x_i, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(xi)):
            return _hold(xi.shape[0])
        with np.errstate(over="ignore", invalid="ignore", under="ignore", divide="ignore"):
            estimate = estimator(xi, y_i, np.asarray(x_nb, dtype=np.float64).reshape(
                -1, xi.shape[0]), np.asarray(y_nb, dtype=np.float64).reshape(-1))
    if compiled:  # d = 2, 3 and ordinary inputs: the same equations in floats
        fast = scalar.step(x_i, y_i, x_nb, y_nb, c_nb, sensed_rel, params, certify, estimate)
        if fast is not None:
            return StepResult(*fast)  # type: ignore[arg-type]
    # Absurd but finite inputs (readings of 1e200, coordinates of 1e150) overflow on the
    # way to a certificate; those paths end in inf (not certified), checked below, so the
    # floating-point warnings say nothing the result does not.
    with np.errstate(over="ignore", invalid="ignore", under="ignore", divide="ignore"):
        return _agent_step(x_i, y_i, x_nb, y_nb, c_nb, sensed_rel, params, estimate, certify)


def _hold(d: int) -> StepResult:
    """The step without a position: nothing is defined, so hold still."""
    zero = np.zeros(d)
    return StepResult(zero, zero, zero, zero, 0.0, 0.0, 0.0, math.inf, math.inf, math.inf,
                      EstimateStatus.INVALID_SELF, 0)


def _agent_step(x_i: npt.ArrayLike, y_i: float, x_nb: npt.ArrayLike, y_nb: npt.ArrayLike,
                c_nb: npt.ArrayLike, sensed_rel: npt.ArrayLike, params: AgentParams,
                estimate: GradientEstimate | None, certify: bool) -> StepResult:
    """The numpy step with Λ (``estimate`` None) or a comparison method's ``estimate``."""
    xi = np.asarray(x_i, dtype=np.float64).reshape(-1)
    d = xi.shape[0]
    xn = np.asarray(x_nb, dtype=np.float64).reshape(-1, d)
    yn = np.asarray(y_nb, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(xi)):
        return _hold(d)
    est = estimate
    if est is None:
        est = estimate_gradient(xi, y_i, xn, yn, min_distance=params.min_distance,
                                cond_limit=params.cond_limit)
    pot = formation_potential(xi, xn, c_nb, sensed_rel, params.potential)
    ok = est.ok
    grad_est = est.gradient
    grad_phi = pot.gradient
    if params.formation:
        lam = formation_weight(grad_est, grad_phi, pot.value, lambda0=params.lambda0,
                               phi_bound=params.phi_bound, sigma=SIGMAS[params.sigma],
                               estimate_ok=ok, rule=params.weight)
    else:
        lam = 1.0 if ok else 0.0
    alpha = step_size(grad_est, grad_phi, pot.value, lipschitz=params.lipschitz,
                      lipschitz_phi=params.lipschitz_phi, c=params.c,
                      phi_bound=params.phi_bound, estimate_ok=ok)
    if pot.nearest <= params.potential.r_safe:
        lam = 0.0  # inside the safety distance: escape along −∇φ, whatever the method
    p = lam * grad_est + (1.0 - lam) * grad_phi
    norm_p = scaled_norm(p)
    rel = np.asarray(sensed_rel, dtype=np.float64).reshape(-1, d)
    cap = step_cap(np.linalg.norm(rel, axis=1), params)
    alpha_eff = alpha
    if norm_p > 0.0 and alpha * norm_p > cap:
        alpha_eff = cap / norm_p
    u = -alpha_eff * p

    delta = math.inf
    if est.bound is not None:
        delta = est.bound
    elif certify and ok and estimate is None:
        delta = slab_bound(xi, y_i, xn, yn, params.lipschitz, grad_est,
                           min_distance=params.min_distance).bound
    if not delta >= 0.0:  # NaN from absurd readings: not certified
        delta = math.inf
    dbar = delta_bar(delta, lam, grad_est, grad_phi)
    if not dbar >= 0.0:
        dbar = math.inf
    return StepResult(u, grad_est, grad_phi, p, lam, alpha, alpha_eff, pot.value, delta,
                      dbar, est.status, int(np.count_nonzero(est.used)))
