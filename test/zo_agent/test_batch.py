"""The vectorised step equals the per-agent step, agent by agent, to 1e-12."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zo_agent import AgentParams, agent_step
from zo_agent.core import batch
from zo_agent.core.batch import Graph, batch_step
from zo_agent.core.estimator import sign_patterns
from zo_agent.core.formation import PotentialParams
from zo_field.world import shapes
from zo_field.world.sensing import sensed_relative

FIELDS = ("u", "grad_est", "grad_phi", "p", "lam", "alpha", "alpha_eff", "phi", "delta",
          "delta_bar")


def _formation(name: str) -> shapes.Formation:
    kind, _, arg = name.partition(":")
    if kind == "lattice":
        return shapes.lattice(int(arg), 4.0)
    return {"hexagon": lambda: shapes.hexagon(4.0), "centre": lambda: shapes.hexagon_centre(4.0),
            "octahedron": lambda: shapes.octahedron(4.0)}[kind]()


def _compare(form: shapes.Formation, x: np.ndarray, y: np.ndarray,
             params: AgentParams) -> None:
    nbs = [list(nb) for nb in form.neighbours]
    cs = [form.displacements(i) for i in range(form.n)]
    got = batch_step(x, y, Graph.of(nbs, cs, form.dimension), params)
    for i in range(form.n):
        want = agent_step(x[i], float(y[i]), x[nbs[i]], y[nbs[i]], cs[i],
                          sensed_relative(x, i, params.sensing_radius), params)
        for name in FIELDS:
            a, b = np.asarray(getattr(want, name)), getattr(got, name)[i]
            both_inf = np.isinf(a) & np.isinf(b) & (np.sign(a) == np.sign(b))
            close = np.isclose(a, b, rtol=1e-12, atol=1e-12) | both_inf
            assert np.all(close), (name, i, a, b)
        assert int(want.status) == got.status[i] and want.n_used == got.n_used[i]


@settings(max_examples=60, deadline=None)
@given(shape=st.sampled_from(["hexagon", "centre", "lattice:2", "lattice:3", "octahedron"]),
       kind=st.sampled_from(["barrier", "additive", "exponential"]),
       spread=st.sampled_from([0.6, 1.0, 2.5, 8.0]), seed=st.integers(0, 2**31 - 1),
       formation=st.booleans(), weight=st.sampled_from(["paper", "potential"]))
def test_batch_equals_agent_step(shape: str, kind: str, spread: float, seed: int,
                                 formation: bool, weight: str) -> None:
    form = _formation(shape)
    rng = np.random.default_rng(seed)
    # From crowded (agents within r_safe of each other) to spread out; readings of a
    # quadratic with noise, so Λ, the barrier, the cap and the certificate all vary.
    x = rng.uniform(-spread, spread, (form.n, form.dimension)) * form.n ** (1 / form.dimension)
    y = np.sum((x - 3.0) ** 2, axis=1) + rng.normal(0.0, 0.1, form.n)
    params = AgentParams(lipschitz=4.0, lipschitz_phi=12.0, formation=formation,
                         potential=PotentialParams(kind=kind), weight=weight)
    _compare(form, x, y, params)


def test_batch_handles_coincident_collinear_and_invalid_agents() -> None:
    form = _formation("centre")
    rng = np.random.default_rng(1)
    x = rng.uniform(-3.0, 3.0, (form.n, 2))
    x[1] = x[0]  # coincident
    x[3] = x[2] + 1e-12
    x[4:7, 1] = 0.0  # collinear
    y = np.sum(x ** 2, axis=1)
    y[5] = np.nan  # an unusable reading
    params = AgentParams(lipschitz=2.0, lipschitz_phi=12.0)
    _compare(form, x, y, params)
    x[6] = np.nan  # an agent without a position holds still
    y[6] = 0.0
    got = batch_step(x, y, Graph.of([list(nb) for nb in form.neighbours],
                                    [form.displacements(i) for i in range(form.n)], 2), params)
    assert np.all(got.u[6] == 0.0) and got.status[6] == 2


@pytest.mark.parametrize("kind", ["barrier", "additive"])
def test_batch_without_certificates_leaves_delta_infinite(kind: str) -> None:
    form = _formation("lattice:2")
    x = np.asarray(form.positions, dtype=np.float64) * 1.1
    y = np.sum(x ** 2, axis=1)
    params = dataclasses.replace(AgentParams(lipschitz=2.0, lipschitz_phi=12.0),
                                 potential=PotentialParams(kind=kind))
    graph = Graph.of([list(nb) for nb in form.neighbours],
                     [form.displacements(i) for i in range(form.n)], 2)
    assert np.all(np.isinf(batch_step(x, y, graph, params, certify=False).delta))


@pytest.mark.parametrize("d", [2, 3])
def test_the_compiled_slab_kernel_equals_its_python_bit_for_bit(d: int) -> None:
    """numba's kernel of the slab certificate against the same code run by Python, on
    random slabs with an unused slot, near-parallel pairs, inf and NaN among the numbers:
    the same bits, NaN where NaN (as numpy's max and min propagate it)."""
    rng = np.random.default_rng(d)
    width, n = 5, 40
    v = rng.normal(size=(d, width, n))
    v /= np.sqrt(np.sum(v * v, axis=0))
    v[:, 1, :5] = v[:, 0, :5] * (1.0 + 1e-12)  # near-parallel directions
    q = rng.normal(size=(width, n))
    a = rng.uniform(0.0, 0.5, size=(width, n))
    q[2, 7], a[3, 8], v[0, 0, 9] = np.inf, np.nan, np.nan
    used = rng.uniform(size=(width, n)) > 0.15
    lam = rng.normal(size=(d, n))
    sub = batch._subsets(width, d)
    agent, which = np.nonzero(np.all(used.T[:, sub], axis=2))
    args = (v, q, a, used, lam, agent.astype(np.intp), sub[which],
            np.ascontiguousarray(sign_patterns(d)))
    with np.errstate(all="ignore"):  # Python's float ops on inf and NaN warn; numba's don't
        want = batch._farthest_vertices(*args)
    got = batch._compiled_farthest()(*args)
    assert np.array_equal(want, got, equal_nan=True)
    assert np.isnan(want).any() and np.isfinite(want).sum() > n // 2  # both kinds present
