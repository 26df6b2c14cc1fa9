"""The composed agent step: always finite, the right status, the safety cap."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from zo_agent.estimator import EstimateStatus
from zo_agent.step import AgentParams, agent_step, step_cap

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
    with pytest.raises(ValueError, match="lipschitz must be finite and > 0, got -1"):
        AgentParams(lipschitz=-1.0, lipschitz_phi=1.0)
    with pytest.raises(ValueError, match="sigma 'cube'"):
        AgentParams(lipschitz=1.0, lipschitz_phi=1.0, sigma="cube")
