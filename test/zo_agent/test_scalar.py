"""The float path of agent_step (zo_agent.core.scalar) equals the numpy reference to 1e-12,
takes the ordinary inputs of a run, and hands the others to the reference."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zo_agent import AgentParams, agent_step
from zo_agent.core import scalar
from zo_agent.core.estimator import EstimateStatus, GradientEstimate, slab_bound
from zo_agent.core.formation import PotentialParams
from zo_agent.core.step import StepResult, reference_step
from zo_field.world import shapes
from zo_field.world.sensing import sensed_relative

FIELDS = ("u", "grad_est", "grad_phi", "p", "lam", "alpha", "alpha_eff", "phi", "delta",
          "delta_bar")
SHAPES = {"hexagon": lambda: shapes.hexagon(4.0), "centre": lambda: shapes.hexagon_centre(4.0),
          "lattice": lambda: shapes.lattice(2, 4.0), "octahedron": lambda: shapes.octahedron(4.0),
          "tetrahedron": lambda: shapes.tetrahedron(4.0)}


def _equal(want: StepResult, got: StepResult) -> None:
    for name in FIELDS:
        a, b = np.asarray(getattr(want, name)), np.asarray(getattr(got, name))
        both_inf = np.isinf(a) & np.isinf(b) & (np.sign(a) == np.sign(b))
        assert np.all(np.isclose(a, b, rtol=1e-12, atol=1e-12) | both_inf), (name, a, b)
    assert want.status == got.status and want.n_used == got.n_used


def _inputs(form: shapes.Formation, x: np.ndarray, y: np.ndarray, i: int,
            radius: float) -> tuple[np.ndarray, float, np.ndarray, np.ndarray, np.ndarray,
                                    np.ndarray]:
    nb = list(form.neighbours[i])
    return (x[i], float(y[i]), x[nb], y[nb], form.displacements(i),
            sensed_relative(x, i, radius))


@settings(max_examples=80, deadline=None)
@given(shape=st.sampled_from(sorted(SHAPES)), kind=st.sampled_from(["additive", "barrier"]),
       spread=st.sampled_from([0.05, 0.3, 1.0, 3.0]), seed=st.integers(0, 2**31 - 1),
       formation=st.booleans(), weight=st.sampled_from(["paper", "potential"]),
       lipschitz=st.sampled_from([2.0, 4.0, 50.0]), far=st.sampled_from([0.0, 30.0]))
def test_float_path_equals_the_reference(shape: str, kind: str, spread: float, seed: int,
                                         formation: bool, weight: str, lipschitz: float,
                                         far: float) -> None:
    """Formed groups with their shape perturbed (nearly symmetric neighbourhoods, where slabs
    are parallel and vertices nearly coincide) to scattered ones, near and far from the
    source of a noisy quadratic."""
    form = SHAPES[shape]()
    rng = np.random.default_rng(seed)
    x = np.asarray(form.positions, dtype=np.float64) * rng.uniform(0.8, 1.3)
    x = x + rng.normal(0.0, spread, x.shape)
    source = np.full(form.dimension, far)
    y = np.sum((x - source) ** 2, axis=1) + rng.normal(0.0, 0.05, form.n)
    params = AgentParams(lipschitz=lipschitz, lipschitz_phi=12.0, formation=formation,
                         potential=PotentialParams(kind=kind), weight=weight)
    for i in range(form.n):
        args = _inputs(form, x, y, i, params.sensing_radius)
        _equal(reference_step(*args, params), agent_step(*args, params))


@settings(max_examples=60, deadline=None)
@given(shape=st.sampled_from(sorted(SHAPES)), seed=st.integers(0, 2**31 - 1),
       formation=st.booleans(), status=st.sampled_from(list(EstimateStatus)[:2]),
       bound=st.sampled_from([None, 0.0, 0.7, -1.0]))
def test_a_comparison_estimate_takes_the_float_path_and_equals_the_reference(
        shape: str, seed: int, formation: bool, status: EstimateStatus,
        bound: float | None) -> None:
    """A comparison method's estimate in place of Λ (the exact gradient, a centralised fit,
    the two-point estimator): the float path steps with it, equal to the reference, takes
    its bound as δ (a negative one is none), and asks the estimator once a step."""
    form = SHAPES[shape]()
    rng = np.random.default_rng(seed)
    x = np.asarray(form.positions, dtype=np.float64) + rng.normal(0.0, 0.3, (form.n,
                                                                          form.dimension))
    y = np.sum((x - 20.0) ** 2, axis=1)
    params = AgentParams(lipschitz=4.0, lipschitz_phi=12.0, formation=formation)
    asked = []

    def estimator(xi: np.ndarray, yi: float, xn: np.ndarray, yn: np.ndarray
                  ) -> GradientEstimate:
        asked.append(xi)
        grad = rng.normal(0.0, 5.0, xi.shape[0]) if status is EstimateStatus.OK else (
            np.zeros(xi.shape[0]))
        return GradientEstimate(grad, status, rng.random(xn.shape[0]) < 0.7, xi.shape[0],
                                bound)

    for i in range(form.n):
        args = _inputs(form, x, y, i, params.sensing_radius)
        draws = rng.bit_generator.state
        want = reference_step(*args, params, estimator=estimator)
        rng.bit_generator.state = draws  # the same estimate again
        fast = scalar.step(*args, params, True, estimator(*args[:4]))
        assert fast is not None, i
        rng.bit_generator.state = draws
        got = agent_step(*args, params, estimator=estimator)
        _equal(want, got)
        assert got.status is status
        assert got.delta == (bound if bound is not None and bound >= 0.0 else np.inf)
        for name in FIELDS:  # agent_step is the float path's result, bit for bit
            assert np.array_equal(getattr(StepResult(*fast), name), getattr(got, name)), name
    assert len(asked) == 3 * form.n


def test_a_run_takes_the_float_path() -> None:
    """Every agent of a formed group, 2-D and 3-D, steps in floats (no silent fallback).
    L above the field's own 2: with L = 2 exactly every slab is tight at ∇f and P is a point,
    which the enumeration's tolerance keeps and the clipper hands to the reference."""
    params = AgentParams(lipschitz=4.0, lipschitz_phi=12.0)
    for name in ("centre", "lattice", "octahedron", "tetrahedron"):
        form = SHAPES[name]()
        rng = np.random.default_rng(3)
        x = np.asarray(form.positions, dtype=np.float64) + rng.normal(0.0, 0.1, (form.n,
                                                                              form.dimension))
        y = np.sum((x - 20.0) ** 2, axis=1)
        for i in range(form.n):
            fast = scalar.step(*_inputs(form, x, y, i, params.sensing_radius), params, True)
            assert fast is not None, (name, i)
            assert np.isfinite(fast[8]), (name, i)  # certified


@pytest.mark.parametrize("case", ["nan_reading", "lost_pose", "escape", "exponential",
                                  "empty_polytope", "huge", "d4", "many_neighbours"])
def test_unusual_inputs_take_the_reference(case: str) -> None:
    form = SHAPES["centre"]()
    rng = np.random.default_rng(5)
    x = np.asarray(form.positions, dtype=np.float64) + rng.normal(0.0, 0.1, (form.n, 2))
    y = np.sum((x - 20.0) ** 2, axis=1)
    params = AgentParams(lipschitz=2.0, lipschitz_phi=12.0)
    if case == "nan_reading":
        y[1] = np.nan
    elif case == "lost_pose":
        x[1] = np.nan
    elif case == "escape":
        x[1] = x[0] + [0.5, 0.0]
    elif case == "exponential":
        params = dataclasses.replace(params, potential=PotentialParams(kind="exponential"))
    elif case == "empty_polytope":  # L far below the field's 2: no gradient fits every slab
        params = dataclasses.replace(params, lipschitz=1e-3)
    elif case == "huge":
        y = y * 1e99
    args = _inputs(form, x, y, 0, params.sensing_radius)
    if case == "d4":
        args = (np.zeros(4), 0.0, rng.normal(size=(5, 4)), rng.normal(size=5),
                rng.normal(size=(5, 4)), np.zeros((0, 4)))
    elif case == "many_neighbours":  # more than MAX_SLABS: planes no longer fit an int64
        m = scalar.MAX_SLABS + 1
        angle = np.linspace(0.0, 2.0 * np.pi, m, endpoint=False)
        x_nb = 4.0 * np.stack([np.cos(angle), np.sin(angle)], axis=1)
        args = (np.zeros(2), 800.0, x_nb, np.sum((x_nb - 20.0) ** 2, axis=1), -x_nb,
                np.zeros((0, 2)))
    certify = case != "d4"  # the slab certificate itself is for d = 2 and 3
    assert scalar.step(*args, params, certify) is None
    _equal(reference_step(*args, params, certify=certify),
           agent_step(*args, params, certify=certify))


@settings(max_examples=200, deadline=None)
@given(d=st.sampled_from([2, 3]), m=st.integers(2, 7), seed=st.integers(0, 2**31 - 1),
       symmetric=st.booleans(), tight=st.booleans())
def test_clipped_polytope_equals_the_enumeration(d: int, m: int, seed: int, symmetric: bool,
                                                 tight: bool) -> None:
    """Both clippers against slab_bound's enumeration of every vertex, on exact readings of
    ‖x − c‖² (L = 2), with neighbours in general position or nearly opposite (parallel
    slabs). With L = 3 P has an interior and they agree to 1e-12. With L = 2 exactly every
    slab is tight at ∇f and P is that point: both then return ‖∇f − Λ‖ to the rounding of
    vertices solved from near-parallel pairs: the enumeration's own noise, about
    1e-16 · |q| / |det| with |det| ≥ 1e-8, up to 1e-6 of a small δ (seed 870 at d = 2,
    m = 6: 1.5e-7 relative, the same with the plain-Python clippers of 1085dda)."""
    if m < d:
        return
    rng = np.random.default_rng(seed)
    x_i = rng.normal(0.0, 2.0, d)
    dirs = rng.normal(size=(m, d))
    if symmetric:
        dirs[1::2] = -dirs[0::2][: m // 2] + rng.normal(0.0, 1e-6, (m // 2, d))
    x_nb = x_i + dirs / np.linalg.norm(dirs, axis=1)[:, None] * rng.uniform(1.0, 5.0, (m, 1))
    centre = rng.normal(0.0, 10.0, d)
    y_i = float(np.sum((x_i - centre) ** 2))
    y_nb = np.sum((x_nb - centre) ** 2, axis=1)
    pad = [0.0] * (3 - d)
    ok, grad, _, vs, qs, ds = scalar.gradient(d, np.array([*x_i, *pad]), y_i,
                                              np.array([[*r, *pad] for r in x_nb]), y_nb,
                                              1e-6, 1e4)
    if not ok:
        return
    lipschitz, rel = (2.0, 1e-6) if tight else (3.0, 1e-12)
    want = slab_bound(x_i, y_i, x_nb, y_nb, lipschitz, np.asarray(grad[:d])).bound
    for name in ("general", "2d") if d == 2 else ("general",):
        try:
            got = (scalar.certificate_2d(vs, qs, ds, lipschitz, grad) if name == "2d"
                   else scalar.certificate(d, vs, qs, ds, lipschitz, grad))
        except scalar.Fallback:
            continue  # the reference takes it (the step tests cover that path)
        assert got == pytest.approx(want, rel=rel), (name, got, want)


def _jittered_inputs(name: str, seed: int, params: AgentParams) -> tuple[
        shapes.Formation, tuple[np.ndarray, float, np.ndarray, np.ndarray, np.ndarray,
                                np.ndarray]]:
    """Shape ``name`` jittered by 0.1 (generator ``seed``) on a quadratic field: the shape
    and the step inputs of its agent 0."""
    form = SHAPES[name]()
    rng = np.random.default_rng(seed)
    x = np.asarray(form.positions, dtype=np.float64) + rng.normal(0.0, 0.1, (form.n,
                                                                          form.dimension))
    y = np.sum((x - 20.0) ** 2, axis=1)
    return form, _inputs(form, x, y, 0, params.sensing_radius)


def test_one_compiled_kernel_takes_every_input_layout() -> None:
    """Lists, read-only arrays (decoded messages) and strided views, 2-D and 3-D, give the
    reference's result through the one compiled kernel: a new array type would compile
    another (20 s) in the middle of a run."""
    params = AgentParams(lipschitz=4.0, lipschitz_phi=12.0)
    for name in ("centre", "octahedron"):
        form, args = _jittered_inputs(name, 7, params)
        want = reference_step(*args, params)
        frozen = []
        for a in args:
            b = np.array(a)
            b.flags.writeable = False
            frozen.append(b)
        wide = np.zeros((len(args[2]), 2 * form.dimension))
        wide[:, ::2] = args[2]
        strided = (args[0], args[1], wide[:, ::2], *args[3:])
        listed = tuple(np.asarray(a).tolist() for a in args)
        for variant in (args, tuple(frozen), strided, listed):
            _equal(want, agent_step(*variant, params))  # type: ignore[arg-type]
    assert len(scalar._kernel.signatures) == 1  # type: ignore[attr-defined]


def test_the_kernel_takes_the_callers_arrays_and_leaves_them_as_they_were() -> None:
    """The float path hands arrays of the kernel's own type to it uncopied (a node's
    decoded inputs are): the kernel must only read them."""
    params = AgentParams(lipschitz=4.0, lipschitz_phi=12.0)
    for name in ("centre", "octahedron"):
        args = tuple(np.array(a) for a in _jittered_inputs(name, 11, params)[1])
        assert all(scalar._kernel_array(a) is a for a in args if np.ndim(a) > 0)
        before = [a.copy() for a in args]
        agent_step(*args, params)
        for a, b in zip(args, before, strict=True):
            assert np.array_equal(a, b)
