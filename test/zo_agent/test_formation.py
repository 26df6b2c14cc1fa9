"""φ, ∇φ, λ and α (Section IV, Theorem 2)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from zo_agent.core.formation import (
    PotentialParams,
    formation_potential,
    formation_weight,
    laplacian_lipschitz,
    sigma_identity,
    step_size,
)

seeds = st.integers(min_value=0, max_value=2**32 - 1)


def _config(rng: np.random.Generator, d: int):
    """A configuration with every sensed agent strictly outside r_safe."""
    while True:
        x_i = rng.normal(size=d) * 3
        x_nb = x_i + rng.normal(size=(3, d)) * 3
        c = rng.normal(size=(3, d)) * 3
        sensed = rng.normal(size=(4, d)) * 2.5
        if np.min(np.linalg.norm(sensed, axis=1)) > 1.1:
            return x_i, x_nb, c, sensed


def _fd_gradient(fun, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    out = np.empty_like(x)
    for k in range(x.size):
        e = np.zeros_like(x)
        e[k] = h
        out[k] = (fun(x + e) - fun(x - e)) / (2 * h)
    return out


@pytest.mark.parametrize("kind", ["barrier", "additive", "exponential"])
@given(seed=seeds, d=st.integers(2, 3))
def test_gradient_matches_finite_differences(kind: str, seed: int, d: int) -> None:
    rng = np.random.default_rng(seed)
    x_i, x_nb, c, sensed_abs = _config(rng, d)
    sensed_abs = x_i + sensed_abs  # sensed agents fixed in the world
    params = PotentialParams(kind=kind)  # type: ignore[arg-type]
    phi = lambda z: formation_potential(z, x_nb, c, sensed_abs - z, params).value  # noqa: E731
    pot = formation_potential(x_i, x_nb, c, sensed_abs - x_i, params)
    # Stay off the smooth step's kinks (r = r_safe + margin) where FD is inaccurate.
    r = np.linalg.norm(sensed_abs - x_i, axis=1)
    if np.any(np.abs(r - 2.5) < 1e-3):
        return
    assert_allclose(pot.gradient, _fd_gradient(phi, x_i), rtol=1e-5, atol=1e-5 * (1 + pot.value))


def test_barrier_is_gamma_away_from_others_and_infinite_at_r_safe() -> None:
    x_i = np.zeros(2)
    nb = np.array([[4.0, 0.0], [0.0, 4.0]])
    c = np.array([[-4.0, 0.5], [0.0, -4.0]])
    far = formation_potential(x_i, nb, c, np.array([[3.0, 0.0]]))
    assert far.value == pytest.approx(far.gamma) == pytest.approx(0.25)
    values = [formation_potential(x_i, nb, c, np.array([[r, 0.0]])).value
              for r in (2.0, 1.5, 1.1, 1.01, 1.001)]
    assert all(a < b for a, b in itertools.pairwise(values))
    assert values[-1] > 1e5
    inside = formation_potential(x_i, nb, c, np.array([[0.9, 0.0]]))
    assert inside.value == math.inf
    assert_allclose(inside.gradient, [1.0, 0.0])  # −∇φ points away from the violator


def test_paper_exponential_form_barely_reacts_to_a_collision() -> None:
    # paper-notes item 1: γ/e^β changes by at most a factor e.
    x_i, nb, c = np.zeros(2), np.array([[4.0, 0.0]]), np.array([[-3.0, 0.0]])
    params = PotentialParams(kind="exponential")
    far = formation_potential(x_i, nb, c, np.zeros((0, 2)), params).value
    close = formation_potential(x_i, nb, c, np.array([[1.0001, 0.0]]), params).value
    assert close / far == pytest.approx(math.e, rel=1e-3)


def test_non_finite_neighbour_and_sensed_rows_are_ignored() -> None:
    x_i = np.zeros(2)
    nb = np.array([[4.0, 0.0], [math.nan, 1.0]])
    c = np.array([[-4.0, 0.0], [0.0, -4.0]])
    pot = formation_potential(x_i, nb, c, np.array([[math.inf, 0.0], [3.0, 0.0]]))
    assert pot.value == 0.0 and np.all(pot.gradient == 0.0) and pot.nearest == 3.0


@given(seed=seeds, phi=st.floats(0, 1e6), phi_bound=st.floats(1e-3, 10),
       lambda0=st.floats(0, 1))
def test_lambda_within_zero_and_lambda0(seed: int, phi: float, phi_bound: float,
                                        lambda0: float) -> None:
    rng = np.random.default_rng(seed)
    g1, g2 = rng.normal(size=2) * 100, rng.normal(size=2)
    lam = formation_weight(g1, g2, phi, lambda0=lambda0, phi_bound=phi_bound)
    assert 0.0 <= lam <= lambda0


def test_lambda_special_cases() -> None:
    g, h = np.array([3.0, 0.0]), np.array([1.0, 1.0])
    assert formation_weight(g, h, 0.0, lambda0=0.8) == 0.8  # φ = 0: σ(φ) = 0
    assert formation_weight(h, h, 5.0, lambda0=0.8) == 0.8  # Λ = ∇φ: 0/0
    assert formation_weight(g, h, math.inf) == 0.0  # collision: formation only
    assert formation_weight(g, h, 0.5, estimate_ok=False) == 0.0
    # The rule itself: ‖∇φ‖/‖Λ − ∇φ‖ · σ(Φ)/σ(φ) with σ(z) = z.
    lam = formation_weight(g, h, 4.0, phi_bound=1.0, sigma=sigma_identity)
    assert lam == pytest.approx(math.sqrt(2) / math.sqrt(5) / 4)


@given(seed=seeds, phi=st.floats(0, 10), c=st.floats(1e-3, 1e3))
def test_alpha_within_theorem2_interval(seed: int, phi: float, c: float) -> None:
    rng = np.random.default_rng(seed)
    g1, g2 = rng.normal(size=2) * 50, rng.normal(size=2)
    lip, lip_phi = 11.92, 14.0
    a = step_size(g1, g2, phi, lipschitz=lip, lipschitz_phi=lip_phi, c=c, phi_bound=1.0)
    assert 0.0 < a <= min(1 / lip, 1 / lip_phi)
    if phi <= 1.0:
        assert a <= 2 * c / np.sum((g1 - g2) ** 2) * (1 + 1e-12)
    else:  # ᾱ only applies while φ ≤ Φ (paper-notes item 6)
        assert a == min(1 / lip, 1 / lip_phi)


def test_laplacian_lipschitz_of_hexagon_ring() -> None:
    ring = [[(i - 1) % 6, (i + 1) % 6] for i in range(6)]
    assert laplacian_lipschitz(ring) == pytest.approx(8.0)  # λ_max(C6) = 4


def test_coincident_agents_escape_along_their_own_formation_directions() -> None:
    from zo_agent.core.formation import PotentialParams, formation_potential
    here = np.zeros(2)
    nb = np.array([[4.0, 0.0], [0.0, 4.0]])
    same_spot = np.zeros((1, 2))  # the other agent, at this very position
    a = formation_potential(here, nb, -nb, same_spot, PotentialParams())
    b = formation_potential(here, nb, nb * [[1.0, -1.0]] - nb, same_spot, PotentialParams())
    assert a.value == b.value == np.inf
    assert np.all(np.isfinite(a.gradient)) and np.all(np.isfinite(b.gradient))
    assert not np.allclose(a.gradient, b.gradient)  # different slots: they separate


def _all_gradients(kind: str, seed: int, shape: str, crowd: float) -> np.ndarray:
    """∇_{x_i} φ_i of every agent of a random crowded configuration of ``shape``."""
    from zo_field.world import shapes
    from zo_field.world.sensing import sensed_relative
    form = shapes.build(shape, side=4.0, rings=2)
    rng = np.random.default_rng(seed)
    n, d = form.n, form.dimension
    x = np.empty((n, d))
    placed = 0
    while placed < n:  # agents at least 1.05 apart (outside r_safe = 1) in a small box
        p = rng.uniform(0.0, crowd, d)
        if placed == 0 or np.min(np.linalg.norm(x[:placed] - p, axis=1)) > 1.05:
            x[placed] = p
            placed += 1
    params = PotentialParams(kind=kind)  # type: ignore[arg-type]
    out = np.empty((n, d))
    for i in range(n):
        nb = list(form.neighbours[i])
        pot = formation_potential(x[i], x[nb], form.displacements(i),
                                  sensed_relative(x, i, 4.0), params)
        assert np.isfinite(pot.value)
        out[i] = pot.gradient
    return out


@settings(max_examples=60, deadline=None)
@given(seed=seeds, shape=st.sampled_from(["hexagon", "hexagon_centre", "lattice", "octahedron"]),
       crowd=st.floats(6.0, 20.0))
def test_the_additive_barrier_moves_nobody_but_the_formation(seed: int, shape: str,
                                                             crowd: float) -> None:
    """Σ_i ∇_{x_i} φ_i = 0 with the additive barrier, so equal formation-only steps keep the
    centroid where it is."""
    g = _all_gradients("additive", seed, shape, crowd)
    total = np.linalg.norm(g, axis=1).sum()
    assert np.linalg.norm(g.sum(axis=0)) <= 1e-9 * max(total, 1.0)


def test_the_ratio_barrier_does_move_the_group() -> None:
    """Why the additive form exists: the ratio barrier's 1/β_i weights differ per agent."""
    worst = max(np.linalg.norm(g.sum(axis=0)) / np.linalg.norm(g, axis=1).sum()
                for g in (_all_gradients("barrier", s, "lattice", 9.0) for s in range(10)))
    assert worst > 0.05


def test_the_potential_weight_rule_follows_the_gradient_once_formed() -> None:
    from zo_agent.core.formation import formation_weight

    far = np.array([400.0, 0.0])  # Λ far from the source
    small = np.array([0.1, 0.0])  # ∇φ of a formed group
    paper = formation_weight(far, small, 0.8)
    assert paper < 0.01  # the paper's rule: the crawl
    assert formation_weight(far, small, 0.8, rule="potential") == 1.0
    assert formation_weight(far, small, 4.0, rule="potential") == pytest.approx(1.0 / 16.0)
    assert formation_weight(far, small, 0.0, rule="potential", lambda0=0.7) == 0.7
    assert formation_weight(far, small, math.inf, rule="potential") == 0.0
    assert formation_weight(far, small, 0.8, rule="potential", estimate_ok=False) == 0.0


def test_step_size_with_a_vanishing_gap_is_the_plain_bound() -> None:
    """Λ within 1e-170 of ∇φ: 2c/gap² is beyond a double, and α is min(1/L_φ, 1/L)
    (it raised OverflowError from (√(2c)/gap) ** 2)."""
    alpha = step_size(np.array([1e-170, 0.0]), np.zeros(2), 0.5, lipschitz=2.0,
                      lipschitz_phi=12.0)
    assert alpha == 1.0 / 12.0
