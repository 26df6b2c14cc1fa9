"""Fields: exact minimiser and minimum, gradient, L and PL constants, paths."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from zo_field.world import fields

Q2 = np.array([[3.89, 0.45], [0.45, 5.86]])
Q3 = np.array([[3.0, 0.2, 0.1], [0.2, 4.0, 0.3], [0.1, 0.3, 5.0]])


def _all_fields(d: int) -> list[fields.Field]:
    circle = fields.CirclePath(tuple([0.0] * d), 10.0, 0.05)
    line = fields.LinePath(tuple([1.0] * d), tuple([1.0] + [0.5] * (d - 1)), 0.1)
    q = Q2 if d == 2 else Q3
    return [fields.QuadraticField(q, circle), fields.SinusoidalPLField(line),
            fields.PlumeField(circle)]


@pytest.mark.parametrize("d", [2, 3])
def test_minimiser_min_value_gradient_and_constants(d: int) -> None:
    rng = np.random.default_rng(d)
    for f in _all_fields(d):
        for k in (0, 17, 400):
            xs = f.minimiser(k)
            assert f.value(xs, k)[0] == pytest.approx(f.min_value(k), abs=1e-9)
            assert_allclose(f.gradient(xs, k)[0], 0.0, atol=1e-9)
            pts = xs + rng.normal(size=(500, d)) * 8
            vals = f.value(pts, k)
            assert np.all(vals >= f.min_value(k) - 1e-9)
            # Gradient against central differences.
            h = 1e-5
            fd = np.stack([(f.value(pts + h * e, k) - f.value(pts - h * e, k)) / (2 * h)
                           for e in np.eye(d)], axis=1)
            assert_allclose(f.gradient(pts, k), fd, rtol=1e-5, atol=1e-4)
            # Lipschitz gradient on random pairs.
            other = pts + rng.normal(size=pts.shape)
            lhs = np.linalg.norm(f.gradient(pts, k) - f.gradient(other, k), axis=1)
            assert np.all(lhs <= f.lipschitz * np.linalg.norm(pts - other, axis=1) * (1 + 1e-9))
            # Polyak–Łojasiewicz: ‖∇f‖² ≥ 2s (f − f*).
            if f.pl_constant is not None:
                g2 = np.sum(f.gradient(pts, k) ** 2, axis=1)
                assert np.all(g2 >= 2 * f.pl_constant * (vals - f.min_value(k)) - 1e-9)


def test_quadratic_matches_the_paper_form_and_constants() -> None:
    f = fields.QuadraticField(Q2, fields.CirclePath((0.0, 0.0), 10.0, 0.05))
    x = np.array([[1.0, 2.0]])
    assert f.value(x, 3)[0] == pytest.approx(x[0] @ Q2 @ x[0] + f.zeta(3) @ x[0])
    assert f.lipschitz == pytest.approx(11.92, abs=0.01)  # paper-notes item 3
    assert f.pl_constant == pytest.approx(7.58, abs=0.01)


@pytest.mark.parametrize("d", [2, 3])
def test_quadratic_value_of_one_point_equals_its_row_of_many_to_the_bit(d: int) -> None:
    # The field node evaluates one point at a time (floats), the batch simulator all at
    # once (numpy columns): the same operations in the same order, so the same bits.
    rng = np.random.default_rng(7 + d)
    f = fields.QuadraticField(Q2 if d == 2 else Q3,
                              fields.CirclePath(tuple([0.0] * d), 10.0, 0.05))
    for k in (0, 3, 999):
        pts = rng.normal(size=(50, d)) * 10 ** rng.uniform(-3, 6, size=(50, 1))
        many = f.value(pts, k)
        one = np.array([f.value(p, k)[0] for p in pts])
        assert one.tobytes() == many.tobytes()
        # And both are the paper's form xᵀQx + ζᵀx.
        assert_allclose(many, np.einsum("ni,ij,nj->n", pts, f.q, pts) + pts @ f.zeta(k),
                        rtol=1e-12, atol=1e-9)
        xs = f.minimiser(k)
        xs += 1.0  # a copy: the kept x*_k is not changed
        assert_allclose(f.minimiser(k), xs - 1.0)


def test_quadratic_rejects_non_positive_definite_q() -> None:
    path = fields.CirclePath((0.0, 0.0), 1.0, 0.1)
    with pytest.raises(fields.FieldError, match="positive definite"):
        fields.QuadraticField([[1.0, 0.0], [0.0, 0.0]], path)
    with pytest.raises(fields.FieldError, match="symmetric"):
        fields.QuadraticField([[1.0, 0.5], [0.0, 1.0]], path)
    with pytest.raises(fields.FieldError, match="3 dimensions"):
        fields.QuadraticField(Q2, fields.CirclePath((0.0, 0.0, 0.0), 1.0, 0.1))


@pytest.mark.parametrize(
    "path",
    [
        fields.LinePath((0.0, 0.0), (3.0, 4.0), 0.05),
        fields.CirclePath((1.0, 2.0, 3.0), 10.0, 0.05),
        fields.WaypointPath(((0.0, 0.0), (10.0, 0.0), (10.0, 10.0)), 0.05),
    ],
)
def test_paths_move_at_constant_speed(path: fields.Path) -> None:
    steps = np.linalg.norm(np.diff(np.stack([path.at(k) for k in range(300)]), axis=0), axis=1)
    assert_allclose(steps, 0.05, rtol=1e-4)


def test_waypoints_hold_at_the_end_or_loop() -> None:
    wp = ((0.0, 0.0), (1.0, 0.0))
    assert_allclose(fields.WaypointPath(wp, 0.1).at(1000), [1.0, 0.0])
    assert_allclose(fields.WaypointPath(wp, 0.1, loop=True).at(20), [0.0, 0.0], atol=1e-12)
    assert_allclose(fields.WaypointPath(wp, 0.1, loop=True).at(15), [0.5, 0.0], atol=1e-12)


def test_circle_starts_at_phase() -> None:
    p = fields.CirclePath((0.0, 0.0), 2.0, 0.1, phase=math.pi / 2)
    assert_allclose(p.at(0), [0.0, 2.0], atol=1e-12)
