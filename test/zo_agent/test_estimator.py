"""Λ (eq. gradientEstimate) and its error certificates."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from zo_agent.core.estimator import (
    EstimateStatus,
    estimate_gradient,
    slab_bound,
    theorem1_bound,
)

seeds = st.integers(min_value=0, max_value=2**32 - 1)


def _random_config(rng: np.random.Generator, d: int, m: int, spread: float = 4.0):
    x_i = rng.normal(size=d) * 10
    x_nb = x_i + rng.normal(size=(m, d)) * spread
    return x_i, x_nb


def _random_pd(rng: np.random.Generator, d: int) -> np.ndarray:
    a = rng.normal(size=(d, d))
    return a @ a.T + 0.1 * np.eye(d)


@given(seed=seeds, d=st.integers(1, 4), extra=st.integers(0, 4))
def test_exact_for_affine_fields(seed: int, d: int, extra: int) -> None:
    rng = np.random.default_rng(seed)
    x_i, x_nb = _random_config(rng, d, d + extra)
    a, b = rng.normal(size=d) * 5, rng.normal()
    est = estimate_gradient(x_i, a @ x_i + b, x_nb, x_nb @ a + b)
    assert est.status is EstimateStatus.OK
    assert_allclose(est.gradient, a, rtol=1e-7, atol=1e-7)


@given(seed=seeds, d=st.integers(2, 3), m=st.integers(3, 7))
def test_unchanged_by_neighbour_order(seed: int, d: int, m: int) -> None:
    rng = np.random.default_rng(seed)
    x_i, x_nb = _random_config(rng, d, m)
    q = _random_pd(rng, d)
    f = lambda p: np.einsum("...i,ij,...j->...", p, q, p)  # noqa: E731
    perm = rng.permutation(m)
    a = estimate_gradient(x_i, f(x_i), x_nb, f(x_nb))
    b = estimate_gradient(x_i, f(x_i), x_nb[perm], f(x_nb)[perm])
    assert a.status == b.status
    assert_allclose(a.gradient, b.gradient, rtol=1e-9, atol=1e-9)


@given(seed=seeds, d=st.integers(2, 3), m=st.integers(3, 7))
def test_covariant_under_translation_and_rotation(seed: int, d: int, m: int) -> None:
    rng = np.random.default_rng(seed)
    x_i, x_nb = _random_config(rng, d, m)
    q = _random_pd(rng, d)
    f = lambda p: np.einsum("...i,ij,...j->...", p, q, p)  # noqa: E731
    rot, _ = np.linalg.qr(rng.normal(size=(d, d)))
    shift = rng.normal(size=d) * 20
    # g(z) = f(Rᵀ(z − t)) sampled at z = R x + t gives the same readings.
    a = estimate_gradient(x_i, f(x_i), x_nb, f(x_nb))
    b = estimate_gradient(rot @ x_i + shift, f(x_i), x_nb @ rot.T + shift, f(x_nb))
    assert_allclose(b.gradient, rot @ a.gradient, rtol=1e-8, atol=1e-8)


def test_symmetric_stencil_is_exact_at_its_centre_for_quadratics() -> None:
    # paper-notes item 10: difference quotients are exact at edge midpoints.
    q = np.array([[3.89, 0.45], [0.45, 5.86]])
    x_i = np.array([1.0, -2.0])
    nb = x_i + np.array([[1, 0], [-1, 0], [0, 1], [0, -1]], float)
    f = lambda p: np.einsum("...i,ij,...j->...", p, q, p)  # noqa: E731
    est = estimate_gradient(x_i, f(x_i), nb, f(nb))
    assert_allclose(est.gradient, 2 * q @ x_i, rtol=1e-12)


@pytest.mark.parametrize("d", [2, 3])
def test_slab_bound_holds_on_ten_thousand_random_cases(d: int) -> None:
    rng = np.random.default_rng(12345 + d)
    cases = 10_000 if d == 2 else 5_000
    worst = 0.0
    for _ in range(cases):
        m = int(rng.integers(d, 8))
        x_i, x_nb = _random_config(rng, d, m, spread=float(rng.uniform(0.5, 6)))
        q = _random_pd(rng, d)
        zeta = rng.normal(size=d) * 10
        f = lambda p, q=q, z=zeta: np.einsum("...i,ij,...j->...", p, q, p) + p @ z  # noqa: E731
        lip = 2 * np.max(np.linalg.eigvalsh(q))
        est = estimate_gradient(x_i, f(x_i), x_nb, f(x_nb))
        if not est.ok:
            continue
        true = 2 * q @ x_i + zeta
        b = slab_bound(x_i, f(x_i), x_nb, f(x_nb), lip, est.gradient)
        assert b.feasible
        err = np.linalg.norm(est.gradient - true)
        assert err <= b.bound * (1 + 1e-9) + 1e-9, (m, err, b)
        assert b.bound <= b.parallelotope * (1 + 1e-12)
        worst = max(worst, err / b.bound)
    assert 0.05 < worst <= 1.0  # the bound is not vacuous either


def test_theorem1_bound_fails_with_more_than_d_neighbours() -> None:
    """Exhibit a configuration where Theorem 1's bound is broken (paper-notes item 2)."""
    rng = np.random.default_rng(7)
    q = np.array([[3.89, 0.45], [0.45, 5.86]])
    lip = 2 * np.max(np.linalg.eigvalsh(q))
    f = lambda p: np.einsum("...i,ij,...j->...", p, q, p)  # noqa: E731
    found = None
    for _ in range(20_000):
        x_i = rng.normal(size=2) * 10
        x_nb = x_i + rng.normal(size=(6, 2)) * 4  # hexagon-with-centre: 6 neighbours
        est = estimate_gradient(x_i, f(x_i), x_nb, f(x_nb))
        err = np.linalg.norm(est.gradient - 2 * q @ x_i)
        if est.ok and err > theorem1_bound(x_i, x_nb, lip):
            found = (x_i, x_nb, err)
            break
    assert found is not None, "no counterexample to Theorem 1 in 20,000 random cases"
    x_i, x_nb, err = found
    # ... while the slab bound still holds there.
    est = estimate_gradient(x_i, f(x_i), x_nb, f(x_nb))
    assert err <= slab_bound(x_i, f(x_i), x_nb, f(x_nb), lip, est.gradient).bound


@given(seed=seeds)
def test_theorem1_bound_holds_with_exactly_two_neighbours(seed: int) -> None:
    rng = np.random.default_rng(seed)
    x_i, x_nb = _random_config(rng, 2, 2)
    q = _random_pd(rng, 2)
    f = lambda p: np.einsum("...i,ij,...j->...", p, q, p)  # noqa: E731
    est = estimate_gradient(x_i, f(x_i), x_nb, f(x_nb), cond_limit=1e8)
    if not est.ok:
        return
    lip = 2 * np.max(np.linalg.eigvalsh(q))
    err = np.linalg.norm(est.gradient - 2 * q @ x_i)
    assert err <= theorem1_bound(x_i, x_nb, lip) * (1 + 1e-9)


def test_theorem1_formula_is_the_longer_parallelogram_diagonal() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        x_i, x_nb = _random_config(rng, 2, 2)
        lip = 5.0
        diff = x_nb - x_i
        dist = np.linalg.norm(diff, axis=1)
        v = diff / dist[:, None]
        a = 0.5 * lip * dist
        verts = {s: np.linalg.solve(v, np.array(s) * a)
                 for s in itertools.product((-1, 1), repeat=2)}
        diag = max(np.linalg.norm(verts[(1, 1)] - verts[(-1, -1)]),
                   np.linalg.norm(verts[(1, -1)] - verts[(-1, 1)]))
        assert theorem1_bound(x_i, x_nb, lip) == pytest.approx(diag, rel=1e-9)


class TestDegenerateInputs:
    x_i = np.array([0.0, 0.0])

    def test_collinear_neighbours(self) -> None:
        nb = np.array([[1.0, 1.0], [2.0, 2.0], [-3.0, -3.0]])
        est = estimate_gradient(self.x_i, 0.0, nb, np.array([1.0, 2.0, 3.0]))
        assert est.status is EstimateStatus.DEGENERATE
        assert np.all(np.isfinite(est.gradient))

    def test_coincident_neighbour_is_dropped(self) -> None:
        nb = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
        est = estimate_gradient(self.x_i, 0.0, nb, np.array([5.0, 2.0, 3.0]))
        assert est.status is EstimateStatus.OK
        assert est.used.tolist() == [False, True, True]
        assert_allclose(est.gradient, [2.0, 3.0])

    def test_too_few_neighbours(self) -> None:
        est = estimate_gradient(self.x_i, 0.0, np.array([[1.0, 0.0]]), np.array([1.0]))
        assert est.status is EstimateStatus.DEGENERATE
        est = estimate_gradient(self.x_i, 0.0, np.zeros((0, 2)), np.zeros(0))
        assert est.status is EstimateStatus.DEGENERATE

    @pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
    def test_non_finite_neighbour_reading_is_dropped(self, bad: float) -> None:
        nb = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
        est = estimate_gradient(self.x_i, 0.0, nb, np.array([1.0, bad, -1.0]))
        assert est.used.tolist() == [True, False, True]
        assert est.status is EstimateStatus.DEGENERATE  # remaining two are collinear
        nb2 = np.array([[1.0, 0.0], [0.0, 1.0], [bad, 0.0]])
        est2 = estimate_gradient(self.x_i, 0.0, nb2, np.array([1.0, 2.0, 0.0]))
        assert est2.ok and est2.used.tolist() == [True, True, False]
        assert_allclose(est2.gradient, [1.0, 2.0])

    @pytest.mark.parametrize("bad", [math.nan, math.inf])
    def test_non_finite_own_reading(self, bad: float) -> None:
        nb = np.array([[1.0, 0.0], [0.0, 1.0]])
        est = estimate_gradient(self.x_i, bad, nb, np.array([1.0, 2.0]))
        assert est.status is EstimateStatus.INVALID_SELF
        assert np.all(est.gradient == 0.0)

    def test_absurd_readings_never_give_nan(self) -> None:
        nb = np.array([[1e-5, 0.0], [0.0, 1e-5]])
        est = estimate_gradient(self.x_i, -1.7e308, nb, np.array([1.7e308, 1.7e308]))
        assert np.all(np.isfinite(est.gradient))
