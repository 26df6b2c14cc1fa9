"""Reference simulator: the centralised loop that runs every agent's core step.

It calls :func:`zo_agent.core.step.agent_step` for each agent with exactly the inputs the
agent node receives over ROS (its own and its neighbours' poses and readings in the
formation's neighbour order, and its range sensor's relative positions, in agent-index
order), so the distributed run can be compared with it number for number.

Comparison methods (:data:`METHODS`) swap the gradient source or turn formation
control off, on the same scenario:

* ``paper``: Λ of eq. (gradientEstimate) with formation control (the paper's method);
* ``no_formation``: Λ with λ ≡ 1 (the paper's comparison, Figs. 3–4);
* ``exact``: the exact gradient (first-order oracle), with formation control;
* ``exact_no_formation``: exact gradient, λ ≡ 1;
* ``centralised``: one least-squares affine fit of all n readings, its slope used by
  every agent (a centralised estimate of the gradient at the centroid), with formation;
* ``two_point``: each agent's two-point random-direction estimate
  d · (f(x + μu) − f(x))/μ · u, u uniform on the sphere (two readings per iteration).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from zo_agent.core.batch import Graph, batch_step
from zo_agent.core.certificates import recursive_bound
from zo_agent.core.estimator import EstimateStatus, GradientEstimate
from zo_agent.core.step import AgentParams, Estimator, agent_step
from zo_field.world.fields import Field
from zo_field.world.scenario import Scenario
from zo_field.world.sensing import Sensors, sensed_relative
from zo_msgs_py.units import displacement, velocity_command

FloatArray = npt.NDArray[np.float64]

#: Method name → (formation control on, readings per agent per iteration).
METHODS: dict[str, tuple[bool, int]] = {
    "paper": (True, 1),
    "no_formation": (False, 1),
    "exact": (True, 0),
    "exact_no_formation": (False, 0),
    "centralised": (True, 1),
    "two_point": (True, 2),
}
#: Smoothing radius μ of the two-point estimator.
TWO_POINT_MU = 0.5


def _full(grad: FloatArray, m: int, bound: float | None) -> GradientEstimate:
    d = grad.shape[0]
    return GradientEstimate(np.asarray(grad, float), EstimateStatus.OK, np.ones(m, bool), d,
                            bound)


def _estimator(method: str, field: Field, k: int, x: FloatArray, y: FloatArray,
               rng: np.random.Generator) -> Estimator | None:
    if method in ("paper", "no_formation"):
        return None
    if method in ("exact", "exact_no_formation"):
        def exact(xi: FloatArray, yi: float, xn: FloatArray, yn: FloatArray) -> GradientEstimate:
            return _full(field.gradient(xi, k)[0], xn.shape[0], 0.0)
        return exact
    if method == "centralised":
        design = np.hstack([np.ones((x.shape[0], 1)), x - x.mean(axis=0)])
        coef, *_ = np.linalg.lstsq(design, y, rcond=None)
        slope = np.asarray(coef[1:])

        def central(xi: FloatArray, yi: float, xn: FloatArray, yn: FloatArray) -> GradientEstimate:
            return _full(slope, xn.shape[0], None)
        return central
    if method == "two_point":
        def two_point(xi: FloatArray, yi: float, xn: FloatArray,
                      yn: FloatArray) -> GradientEstimate:
            d = xi.shape[0]
            g = rng.standard_normal(d)
            u = g / float(np.linalg.norm(g))
            y_plus = float(field.value(xi + TWO_POINT_MU * u, k)[0])
            return _full(d * (y_plus - yi) / TWO_POINT_MU * u, xn.shape[0], None)
        return two_point
    raise ValueError(f"unknown method {method!r}; known: {sorted(METHODS)}")


@dataclass
class SimResult:
    """A run's record. K iterations, n agents, d dimensions.

    Attributes:
        method: Method name.
        x: Positions, (K + 1, n, d).
        y: Readings f_k(x_k^i), (K, n).
        u: Commands, (K, n, d).
        grad_est, grad_phi, grad_true: Λ, ∇φ, ∇f_k(x_k^i), each (K, n, d).
        lam, alpha, alpha_eff, phi, delta, delta_bar: (K, n).
        status: :class:`EstimateStatus` values, (K, n).
        x_star: Minimiser x*_k, (K + 1, d).
        f_star: f*_k, (K + 1,).
        error: f_k(x_k^i) − f*_k, (K + 1, n).
        bound: Recursive bound of eq. (recursive) for each agent, (K + 1, n); NaN when
            the field has no PL constant.
    """

    method: str
    x: FloatArray
    y: FloatArray
    u: FloatArray
    grad_est: FloatArray
    grad_phi: FloatArray
    grad_true: FloatArray
    lam: FloatArray
    alpha: FloatArray
    alpha_eff: FloatArray
    phi: FloatArray
    delta: FloatArray
    delta_bar: FloatArray
    status: npt.NDArray[np.int_]
    x_star: FloatArray
    f_star: FloatArray
    error: FloatArray
    bound: FloatArray

    @property
    def iterations(self) -> int:
        return int(self.u.shape[0])


def method_params(params: AgentParams, method: str) -> AgentParams:
    """The agent constants for a comparison method (formation control on or off)."""
    formation, _ = METHODS[method]
    return replace(params, formation=formation and params.formation)


#: How the agents' steps are computed: ``agent`` calls the per-agent step for each agent
#: (what the nodes run: the distributed run equals it bit for bit); ``batch`` computes every
#: agent's step at once (:mod:`zo_agent.core.batch`, equal to rounding, for sweeps).
ENGINES = ("agent", "batch")
#: Methods the batch engine runs (those with the default estimator Λ).
BATCH_METHODS = ("paper", "no_formation")


def simulate(scenario: Scenario, method: str = "paper", *, iterations: int | None = None,
             certify: bool = True, seed: int | None = None,
             engine: str = "agent") -> SimResult:
    """Run a scenario with one method.

    Args:
        scenario: The validated scenario (its initial positions and seed are used).
        method: One of :data:`METHODS`.
        iterations: Overrides the scenario's iteration count.
        certify: Compute the slab bound δ (needed for the recursive bound).
        seed: Seed of the method's own randomness (two-point); default the scenario's.
        engine: One of :data:`ENGINES`.

    Returns:
        A :class:`SimResult`; the same inputs give bit-identical results.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; known: {sorted(METHODS)}")
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; known: {list(ENGINES)}")
    if engine == "batch" and method not in BATCH_METHODS:
        raise ValueError(f"the batch engine runs the methods {list(BATCH_METHODS)}, "
                         f"not {method!r}")
    field = scenario.field
    form = scenario.formation
    params = method_params(scenario.agent, method)
    k_total = scenario.iterations if iterations is None else iterations
    n, d = form.n, form.dimension
    rng = np.random.default_rng(scenario.seed if seed is None else seed)
    nbs = [list(nb) for nb in form.neighbours]
    cs = [form.displacements(i) for i in range(n)]

    x = np.empty((k_total + 1, n, d))
    x[0] = scenario.initial
    shape_kn, shape_knd = (k_total, n), (k_total, n, d)
    y = np.empty(shape_kn)
    u = np.empty(shape_knd)
    g_est, g_phi, g_true = np.empty(shape_knd), np.empty(shape_knd), np.empty(shape_knd)
    lam, alpha, alpha_eff = np.empty(shape_kn), np.empty(shape_kn), np.empty(shape_kn)
    phi, delta, dbar = np.empty(shape_kn), np.empty(shape_kn), np.empty(shape_kn)
    status = np.empty(shape_kn, dtype=np.int_)
    graph = Graph.of(nbs, cs, d)
    sensors = Sensors(scenario.sensors, scenario.seed, n)  # as the field node reads
    for k in range(k_total):
        xk = x[k]
        if engine == "batch":
            y[k] = sensors.read_all(k, field.value(xk, k))
            g_true[k] = field.gradient(xk, k)
            b = batch_step(xk, y[k], graph, params, certify=certify)
            u[k] = displacement(velocity_command(b.u, scenario.dt), scenario.dt)
            g_est[k], g_phi[k], lam[k], alpha[k], alpha_eff[k] = (
                b.grad_est, b.grad_phi, b.lam, b.alpha, b.alpha_eff)
            phi[k], delta[k], dbar[k], status[k] = b.phi, b.delta, b.delta_bar, b.status
            x[k + 1] = xk + u[k]
            continue
        # One evaluation per agent, as the field node does (bit-identical readings).
        yk = sensors.read_all(k, np.array([field.value(xk[i], k)[0] for i in range(n)]))
        y[k] = yk
        g_true[k] = field.gradient(xk, k)
        est = _estimator(method, field, k, xk, yk, rng)
        for i in range(n):
            r = agent_step(xk[i], float(yk[i]), xk[nbs[i]], yk[nbs[i]], cs[i],
                           sensed_relative(xk, i, params.sensing_radius), params,
                           estimator=est, certify=certify)
            # The command goes out as a velocity and is integrated back (see step.py).
            u[k, i] = displacement(velocity_command(r.u, scenario.dt), scenario.dt)
            g_est[k, i], g_phi[k, i] = r.grad_est, r.grad_phi
            lam[k, i], alpha[k, i], alpha_eff[k, i] = r.lam, r.alpha, r.alpha_eff
            phi[k, i], delta[k, i], dbar[k, i] = r.phi, r.delta, r.delta_bar
            status[k, i] = int(r.status)
        x[k + 1] = xk + u[k]

    ks = range(k_total + 1)
    x_star = np.stack([field.minimiser(k) for k in ks])
    f_star = np.array([field.min_value(k) for k in ks])
    error = np.stack([field.value(x[k], k) for k in ks]) - f_star[:, None]
    bound = certified_bound(field, x, f_star, error, alpha_eff, dbar)
    return SimResult(method, x, y, u, g_est, g_phi, g_true, lam, alpha, alpha_eff, phi, delta,
                     dbar, status, x_star, f_star, error, bound)


def certified_bound(field: Field, x: FloatArray, f_star: FloatArray, error: FloatArray,
                    alpha_eff: FloatArray, delta_bar: FloatArray) -> FloatArray:
    """Each agent's recursive bound, eq. (recursive), along a trajectory, restarted from the
    error after an uncertified step (:func:`zo_agent.core.certificates.recursive_bound`).

    η0_k = |f_{k+1}(x_{k+1}) − f_k(x_{k+1})| and η*_k = |f*_k − f*_{k+1}| are evaluated per
    step (Assumption 4 does not hold globally for the paper's field).

    Args:
        field: The field (its PL constant; NaN bounds if it has none).
        x: Positions (K + 1, n, d).
        f_star: f*_k, (K + 1,).
        error: f_k(x_k^i) − f*_k, (K + 1, n).
        alpha_eff: Applied steps, (K, n).
        delta_bar: δ̄_k, (K, n).

    Returns:
        Bounds, (K + 1, n).
    """
    if field.pl_constant is None:
        return np.full_like(error, np.nan)
    k_total = alpha_eff.shape[0]
    f_next_at_next = np.stack([field.value(x[k + 1], k + 1) for k in range(k_total)])
    f_now_at_next = np.stack([field.value(x[k + 1], k) for k in range(k_total)])
    eta0 = np.abs(f_next_at_next - f_now_at_next)
    eta_star = np.abs(np.diff(f_star))
    return recursive_bound(error[0], alpha_eff, field.pl_constant, eta0, eta_star, delta_bar,
                           restart=error)
