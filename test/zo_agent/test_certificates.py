"""δ̄ and Prop. 1's corrected neighbourhood (paper-notes items 7 and 9)."""

from __future__ import annotations

import numpy as np
import pytest

from zo_agent.core.certificates import delta_bar, neighbourhood_radius_sq, recursive_bound


def test_delta_bar_adds_the_formation_part() -> None:
    assert delta_bar(2.0, 0.25, np.array([3.0, 4.0]), np.zeros(2)) == pytest.approx(2.0 + 0.75 * 5)
    assert delta_bar(2.0, 1.0, np.array([3.0, 4.0]), np.zeros(2)) == 2.0


def test_neighbourhood_is_four_times_the_papers_and_bounds_the_fixed_point() -> None:
    eta0, eta_s, s, alpha, db = 0.3, 0.2, 7.58, 0.05, 4.0
    m = neighbourhood_radius_sq(eta0, eta_s, s, alpha, db)
    paper = (eta0 + eta_s) / (2 * alpha * s**2) + db**2 / (4 * s**2)
    assert m == pytest.approx(4 * paper)
    # The recursion's fixed point e* = (η0 + η*)/(sα) + δ̄²/(2s), and quadratic growth
    # f − f* ≥ (s/2)‖x − x̄‖² gives ‖x − x̄‖² ≤ 2e*/s = M.
    k = 2000
    b = recursive_bound(100.0, np.full(k, alpha), s, np.full(k, eta0), np.full(k, eta_s),
                        np.full(k, db))
    assert 2 * b[-1] / s == pytest.approx(m, rel=1e-9)


def test_the_recursion_restarts_after_an_uncertified_step() -> None:
    k, s, alpha = 50, 2.0, 0.1
    dbar = np.full(k, 1.0)
    dbar[10] = np.inf  # one degenerate step
    errors = np.linspace(100.0, 1.0, k + 1)
    kept = recursive_bound(100.0, np.full(k, alpha), s, np.zeros(k), np.zeros(k), dbar)
    assert np.all(np.isinf(kept[11:]))  # without restart: uncertified for good
    b = recursive_bound(100.0, np.full(k, alpha), s, np.zeros(k), np.zeros(k), dbar,
                        restart=errors)
    assert np.isinf(b[11]) and np.all(np.isfinite(b[12:]))  # one iteration uncertified
    np.testing.assert_allclose(b[12], (1 - s * alpha) * errors[11] + 0.5 * alpha)
    np.testing.assert_array_equal(b[:11], kept[:11])
