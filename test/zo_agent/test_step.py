"""The composed agent step: always finite, the right status, the safety cap."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zo_agent.core.estimator import EstimateStatus
from zo_agent.core.step import AgentParams, agent_step, step_cap

PARAMS = AgentParams(lipschitz=11.92, lipschitz_phi=14.0)
X_I = np.zeros(2)
DEGENERATE = EstimateStatus.DEGENERATE
C = np.array([[-4.0, 0.0], [0.0, -4.0], [4.0, 0.0]])


def _finite(r) -> bool:
    return all(np.all(np.isfinite(a)) for a in (r.u, r.p, r.grad_est, r.grad_phi)) and all(
        math.isfinite(v) for v in (r.lam, r.alpha, r.alpha_eff)
    )


@pytest.mark.parametrize(
    ("nb", "y", "status"),
    [
        (np.array([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]]), [1.0, 2.0, 3.0], DEGENERATE),
        (np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]), [1.0, 2.0, 3.0], DEGENERATE),
        (np.array([[4.0, 0.0], [0.0, 4.0], [-4.0, 0.0]]), [math.nan, math.inf, 1.0],
         EstimateStatus.DEGENERATE),
        (np.array([[math.nan, 0.0], [0.0, math.inf], [-4.0, 0.0]]), [1.0, 1.0, 1.0],
         EstimateStatus.DEGENERATE),
        (np.array([[4.0, 0.0], [0.0, 4.0], [-4.0, 0.0]]), [1.0, 2.0, 3.0], EstimateStatus.OK),
    ],
)
def test_degenerate_inputs_give_a_finite_formation_only_step(nb, y, status) -> None:
    r = agent_step(X_I, 0.0, nb, np.array(y), C, np.zeros((0, 2)), PARAMS)
    assert r.status is status
    assert _finite(r)
    if status is not EstimateStatus.OK:
        assert r.lam == 0.0
        np.testing.assert_allclose(r.p, r.grad_phi)


def test_non_finite_own_reading_and_position() -> None:
    nb = np.array([[4.0, 0.0], [0.0, 4.0], [-4.0, 0.0]])
    r = agent_step(X_I, math.nan, nb, np.ones(3), C, np.zeros((0, 2)), PARAMS)
    assert r.status is EstimateStatus.INVALID_SELF and _finite(r) and r.lam == 0.0
    r = agent_step(np.array([math.nan, 0.0]), 1.0, nb, np.ones(3), C, np.zeros((0, 2)), PARAMS)
    assert r.status is EstimateStatus.INVALID_SELF and np.all(r.u == 0.0)


@given(seed=st.integers(0, 2**32 - 1))
def test_step_never_exceeds_the_cap(seed: int) -> None:
    rng = np.random.default_rng(seed)
    nb = rng.normal(size=(3, 2)) * 5
    sensed = rng.normal(size=(3, 2)) * 3
    y = rng.normal(size=3) * 1e3
    r = agent_step(X_I, float(rng.normal() * 1e3), nb, y, C, sensed, PARAMS)
    assert np.linalg.norm(r.u) <= step_cap(np.linalg.norm(sensed, axis=1), PARAMS) * (1 + 1e-12)
    assert _finite(r)
    assert r.alpha_eff <= r.alpha


def test_escape_never_pushes_into_a_third_agent() -> None:
    # Violator at +0.9 (escape towards −x), third agent at −1.2: cap 0.45 · 0.2.
    sensed = np.array([[0.9, 0.0], [-1.2, 0.0]])
    assert step_cap(np.linalg.norm(sensed, axis=1), PARAMS) == pytest.approx(0.45 * 0.2)
    nb = np.array([[4.0, 0.0], [0.0, 4.0], [-4.0, 0.0]])
    r = agent_step(X_I, 0.0, nb, np.zeros(3), C, sensed, PARAMS)
    assert np.linalg.norm(r.u) <= 0.45 * 0.2 * (1 + 1e-12)


def test_escape_inside_safety_distance_even_without_formation_control() -> None:
    from dataclasses import replace
    nb = np.array([[4.0, 0.0], [0.0, 4.0], [-4.0, 0.0]])
    y = np.array([-100.0, 0.0, 100.0])  # gradient pushes towards +x, onto the violator
    for params in (PARAMS, replace(PARAMS, formation=False)):
        r = agent_step(X_I, 0.0, nb, y, C, np.array([[0.8, 0.0]]), params)
        assert r.lam == 0.0 and r.u[0] < 0.0  # moves away from the agent at +0.8


def test_two_capped_agents_cannot_cross_the_safety_distance() -> None:
    rng = np.random.default_rng(0)
    for _ in range(2000):
        a, b = rng.normal(size=2) * 3, rng.normal(size=2) * 3
        dist = np.linalg.norm(a - b)
        if dist <= PARAMS.potential.r_safe:
            continue
        cap_a = step_cap([dist] if dist <= PARAMS.sensing_radius else [], PARAMS)
        direction = (b - a) / dist
        a2, b2 = a + cap_a * direction, b - cap_a * direction  # worst case: head-on
        assert np.linalg.norm(a2 - b2) > PARAMS.potential.r_safe


def test_bad_parameters_name_the_value() -> None:
    with pytest.raises(ValueError, match="lambda0 must be in"):
        AgentParams(lipschitz=1.0, lipschitz_phi=1.0, lambda0=1.5)
    with pytest.raises(ValueError, match="lipschitz must be > 0, got -1"):
        AgentParams(lipschitz=-1.0, lipschitz_phi=1.0)
    with pytest.raises(ValueError, match="sigma must be one of identity, square, got 'cube'"):
        AgentParams(lipschitz=1.0, lipschitz_phi=1.0, sigma="cube")


_R_SAFE = PARAMS.potential.r_safe
_coord = st.floats(-1e150, 1e150, allow_nan=False)
_reading = st.floats(-1e200, 1e200, allow_nan=False)
_scale = st.sampled_from([1e-12, 1e-6, 1e-3, 1.0, 4.0, 1e3, 1e150])


@st.composite
def extreme_inputs(draw: st.DrawFn):  # type: ignore[no-untyped-def]
    d = draw(st.sampled_from([2, 3]))
    x_i = np.array([draw(_coord) for _ in range(d)])
    m = draw(st.integers(0, 6))
    offsets = np.array([[draw(st.floats(-1.0, 1.0)) for _ in range(d)] for _ in range(m)]
                       ).reshape(m, d) * draw(_scale)
    x_nb = x_i + offsets
    y_i = draw(_reading)
    y_nb = np.array([draw(_reading) for _ in range(m)])
    c_nb = np.array([[draw(st.floats(-8.0, 8.0)) for _ in range(d)] for _ in range(m)]
                    ).reshape(m, d)
    s = draw(st.integers(0, 60))
    kind = draw(st.sampled_from(["ulp", "random", "mixed"]))
    dirs = np.array([[draw(st.floats(-1.0, 1.0)) for _ in range(d)] for _ in range(s)]
                    ).reshape(s, d)
    norms = np.linalg.norm(dirs, axis=1)
    dirs = np.where(norms[:, None] > 1e-3, dirs / np.maximum(norms, 1e-300)[:, None],
                    np.eye(d)[0])
    ulp = np.nextafter(_R_SAFE, 2.0)
    radii = np.array([ulp if kind == "ulp" or (kind == "mixed" and draw(st.booleans()))
                      else draw(st.floats(1e-12, 4.0)) for _ in range(s)])
    return x_i, y_i, x_nb, y_nb, c_nb, dirs * radii[:, None]


@settings(max_examples=300, deadline=None)
@given(extreme_inputs())
def test_extreme_finite_inputs_give_a_finite_step_and_a_defined_status(inputs) -> None:
    """Coordinates up to 1e150, distances down to 1e-12, readings up to 1e200, up to 60
    sensed agents one ulp outside r_safe: nothing non-finite and no exception."""
    x_i, y_i, x_nb, y_nb, c_nb, rel = inputs
    d = x_i.shape[0]
    params = AgentParams(lipschitz=11.92, lipschitz_phi=14.0)
    r = agent_step(x_i, y_i, x_nb, y_nb, c_nb, rel, params)
    assert _finite(r), r
    assert r.u.shape == (d,) and isinstance(r.status, EstimateStatus)
    assert 0.0 <= r.lam <= params.lambda0
    assert r.alpha > 0.0  # α never 0 while the agent can move
    assert not math.isnan(r.phi) and r.phi >= 0.0
    assert not math.isnan(r.delta) and r.delta >= 0.0
    assert not math.isnan(r.delta_bar) and r.delta_bar >= 0.0


def test_the_reported_underflow_cases_are_finite() -> None:
    nb = np.array([[4.0, 0], [0, 4.0], [-4.0, 0]])
    for n in (10, 11, 60):
        rel = np.tile([[np.nextafter(1.0, 2.0), 0.0]], (n, 1))
        r = agent_step(np.zeros(2), 0.0, nb, np.zeros(3), -nb, rel, PARAMS)
        assert _finite(r) and r.alpha > 0, n
        assert r.u[0] <= 0.0  # away from the crowd on its +x side, never towards it
    huge = agent_step(np.zeros(2), 0.0, C, np.array([1e200, -1e200, 1e200]), -C,
                      np.zeros((0, 2)), PARAMS)
    assert _finite(huge) and huge.alpha > 0 and not math.isnan(huge.delta_bar)
