"""The reference simulator: deterministic, same core as the nodes, the paper's behaviour."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from zo_agent.core.step import agent_step
from zo_field import sim
from zo_field.analysis import paper
from zo_field.world import scenario
from zo_field.world.scenario import ScenarioError, parse
from zo_field.world.sensing import sensed_all, sensed_relative
from zo_msgs_py.units import displacement, velocity_command

DEFAULT: dict[str, Any] = yaml.safe_load(scenario.builtin("default").read_text())


def _short(iterations: int = 150, **kw: Any) -> scenario.Scenario:
    doc = copy.deepcopy(DEFAULT)
    doc.update(iterations=iterations, **kw)
    return parse(doc)


@pytest.mark.parametrize("method", sorted(sim.METHODS))
def test_deterministic_for_a_seed(method: str) -> None:
    sc = _short(60)
    a, b = sim.simulate(sc, method), sim.simulate(sc, method)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)
    assert np.all(np.isfinite(a.x))


def test_different_seeds_differ() -> None:
    a = sim.simulate(_short(20, seed=1))
    b = sim.simulate(_short(20, seed=2))
    assert not np.array_equal(a.x, b.x)


def test_each_step_is_the_agents_own_core_step() -> None:
    """Recompute iteration k of agent i from only what that agent would receive."""
    sc = _short(40)
    res = sim.simulate(sc)
    form, k = sc.formation, 37
    for i in range(sc.n):
        nb = list(form.neighbours[i])
        xk = res.x[k]
        r = agent_step(xk[i], res.y[k, i], xk[nb], res.y[k, nb], form.displacements(i),
                       sensed_relative(xk, i, sc.agent.sensing_radius), sc.agent)
        # The simulator applies the command as the hub does: sent as u/dt, integrated · dt.
        assert np.array_equal(displacement(velocity_command(r.u, sc.dt), sc.dt), res.u[k, i])
        np.testing.assert_allclose(r.u, res.u[k, i], rtol=1e-15)


def test_sensed_relative_is_radius_limited_and_ordered() -> None:
    x = np.array([[0.0, 0.0], [1.0, 0.0], [5.0, 0.0], [0.0, -2.0]])
    rel = sensed_relative(x, 0, 4.0)
    np.testing.assert_array_equal(rel, [[1.0, 0.0], [0.0, -2.0]])


@settings(max_examples=200)
@given(n=st.integers(1, 9), d=st.integers(2, 3), seed=st.integers(0, 2**32 - 1),
       radius=st.floats(0.0, 30.0))
def test_the_hubs_range_readings_are_the_simulators(n: int, d: int, seed: int,
                                                     radius: float) -> None:
    """sensed_all (the hub, all agents at once) equals sensed_relative (the simulator, one
    agent at a time) bit for bit, coincident agents and the radius's edge included."""
    rng = np.random.default_rng(seed)
    x = np.round(rng.normal(size=(n, d)) * 5, int(rng.integers(0, 3)))  # ties and coincidences
    for i, got in enumerate(sensed_all(x, radius)):
        want = sensed_relative(x, i, radius)
        assert got.shape == want.shape and got.tobytes() == want.tobytes()


def test_paper_method_stays_under_its_recursive_bound_and_apart() -> None:
    sc = _short(600)
    res = sim.simulate(sc)
    m = sim.metrics(res, sc)
    assert m["bound_checked"] and m["bound_violations"] == 0
    assert m["bound_certified_fraction"] == 1.0
    assert m["min_pairwise_distance"] > sc.agent.potential.r_safe
    prop1 = m["prop1"]  # Prop. 1's neighbourhood, per agent, over the steady state
    assert [r["agent"] for r in prop1] == list(range(sc.n))
    assert all(0 < r["M"] < np.inf and r["inside"] == (r["max_sq_distance"] <= r["M"])
               for r in prop1)
    assert m["formed_at"] is not None and m["formed_at"] < 300


def test_recursive_bound_fails_if_delta_is_understated() -> None:
    """The bound check is not vacuous: shrink δ̄ and the certificate breaks."""
    from zo_agent.core.certificates import recursive_bound
    sc = _short(600)
    res = sim.simulate(sc)
    f = sc.field
    eta0 = np.abs(np.stack([f.value(res.x[k + 1], k + 1) - f.value(res.x[k + 1], k)
                            for k in range(res.iterations)]))
    eta_star = np.abs(np.diff(res.f_star))
    b = recursive_bound(res.error[0], res.alpha_eff, f.pl_constant, eta0, eta_star,
                        0.05 * res.delta_bar)
    np.testing.assert_allclose(
        recursive_bound(res.error[0], res.alpha_eff, f.pl_constant, eta0, eta_star,
                        res.delta_bar, restart=res.error), res.bound)
    assert np.any(res.error > b)


@pytest.mark.parametrize("kind", ["sinusoidal", "plume"])
def test_other_fields_run_finite(kind: str) -> None:
    doc = copy.deepcopy(DEFAULT)
    doc["iterations"] = 200
    doc["field"] = {"kind": kind, "path": {"kind": "line", "start": [0.0, 0.0],
                                           "direction": [1.0, 0.0], "speed": 0.05}}
    doc["initial"] = {"kind": "random_box", "low": [-10.0, -10.0], "high": [0.0, 0.0]}
    sc = parse(doc)
    res = sim.simulate(sc)
    assert np.all(np.isfinite(res.x))
    assert sim.metrics(res, sc)["min_pairwise_distance"] > 1.0


def test_three_dimensional_tetrahedron() -> None:
    doc = copy.deepcopy(DEFAULT)
    doc.update(dimension=3, iterations=400)
    doc["formation"] = {"shape": "tetrahedron", "side": 4.0}
    doc["field"] = {"kind": "quadratic", "Q": [[3, 0.2, 0], [0.2, 4, 0], [0, 0, 5]],
                    "path": {"kind": "circle", "centre": [0, 0, 0], "radius": 10, "speed": 0.05}}
    doc["initial"] = {"kind": "random_box", "low": [-20, -20, -5], "high": [-10, -10, 5]}
    sc = parse(doc)
    res = sim.simulate(sc)
    m = sim.metrics(res, sc)
    assert m["bound_violations"] == 0 and m["min_pairwise_distance"] > 1.0
    assert m["mean_centroid_distance"] < 4.0


def test_reproduction_writes_every_figure_and_the_table(tmp_path) -> None:
    doc = copy.deepcopy(DEFAULT)
    claims = paper.reproduce(parse(doc), tmp_path, seeds=[0, 1], methods=["paper", "no_formation"],
                             iterations=700)
    for name in ("fig1_trajectories_formation.png", "fig2_error_formation.png",
                 "fig3_trajectories_no_formation.png", "fig4_error_no_formation.png"):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    table = (tmp_path / "table.md").read_text()
    assert "| paper |" in table and "| no_formation |" in table
    assert len(claims) == 5
    by_text = {c.text.split(" (")[0]: c.holds for c in claims}
    assert by_text["the group forms before it tracks"]


def test_run_seeds_in_worker_processes_gives_the_same_runs() -> None:
    """zo-reproduce --jobs: the runs in two worker processes are those of one process, in
    the same order, bit for bit."""
    sc = parse(copy.deepcopy(DEFAULT))
    seeds, methods = [3, 1], ["paper", "no_formation", "centralised"]
    one, first1, sc1 = paper.run_seeds(sc, seeds, methods, iterations=60)
    two, first2, sc2 = paper.run_seeds(sc, seeds, methods, iterations=60, jobs=2)
    assert one == two and [r["seed"] for r in two["paper"]] == seeds
    assert sc1.seed == sc2.seed == 3 and sorted(first2) == sorted(methods)
    for m in methods:
        assert np.array_equal(first1[m].x, first2[m].x)
    with pytest.raises(ValueError, match="jobs must be >= 1, got 0"):
        paper.run_seeds(sc, seeds, methods, jobs=0)


def test_coincident_agents_separate_within_a_few_iterations_deterministically() -> None:
    doc = copy.deepcopy(DEFAULT)
    pos = parse(doc).initial.copy()
    pos[1] = pos[0]  # agents 0 and 1 start at one point
    pos[3] = pos[2] + [1e-9, 0.0]  # agents 2 and 3 nearly so
    doc["iterations"] = 40
    doc["initial"] = {"kind": "given", "positions": pos.tolist()}
    sc = parse(doc)
    a, b = sim.simulate(sc), sim.simulate(sc)
    np.testing.assert_array_equal(a.x, b.x)  # no randomness in the tie-break
    for i, j in ((0, 1), (2, 3)):
        dist = np.linalg.norm(a.x[:, i] - a.x[:, j], axis=1)
        assert dist[0] < 1e-8 and np.all(dist[15:] > sc.agent.potential.r_safe), (i, j, dist[:16])


def test_the_batch_engine_follows_the_agent_engine() -> None:
    """Equal per step to rounding (test/zo_agent/test_batch.py); over a run the rounding
    differences grow, slowly here, so the first iterations agree to 1e-9."""
    sc = scenario.load(scenario.builtin("default")).replace(iterations=120)
    a, b = sim.simulate(sc), sim.simulate(sc, engine="batch")
    np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.delta_bar, a.delta_bar, rtol=1e-9)
    assert np.array_equal(a.status, b.status)
    with pytest.raises(ValueError, match="batch engine runs the methods"):
        sim.simulate(sc, "exact", engine="batch")
    with pytest.raises(ValueError, match="unknown engine 'gpu'"):
        sim.simulate(sc, engine="gpu")


def test_sensor_noise_dropout_and_faults_are_seeded_and_handled() -> None:
    doc = copy.deepcopy(DEFAULT)
    doc["iterations"] = 400
    doc["sensors"] = {"noise": 0.5, "dropout": 0.05,
                      "faults": [{"agent": 3, "kind": "nan", "from": 100, "to": 150},
                                 {"agent": 5, "kind": "stuck", "from": 200, "to": 300}]}
    sc = parse(doc)
    a, b = sim.simulate(sc), sim.simulate(sc)
    assert np.array_equal(a.y, b.y, equal_nan=True) and np.array_equal(a.x, b.x)  # seeded
    lost = np.isnan(a.y)
    assert lost[100:150, 3].all()  # the NaN fault
    assert 0.03 < lost[:, [0, 1, 2, 4, 6]].mean() < 0.08  # dropout 0.05 elsewhere
    stuck = a.y[200:300, 5]
    assert np.all(stuck == stuck[0]) and np.nanmax(a.y[300:, 5]) > np.nanmin(a.y[300:, 5])
    true = np.stack([sc.field.value(a.x[k], k) for k in range(400)])
    seen = ~lost[:, [0, 1, 2, 4, 6]]
    noise = (a.y - true)[:, [0, 1, 2, 4, 6]][seen]
    assert abs(np.std(noise) - 0.5) < 0.05 and abs(np.mean(noise)) < 0.05
    # A lost own reading is a formation-only step, a lost neighbour's is left out of Λ.
    assert np.all(a.status[100:150, 3] == 2) and np.all(np.isfinite(a.u))
    assert np.all(a.lam[100:150, 3] == 0.0)
    # The batch engine reads the same sensors.
    c = sim.simulate(sc, engine="batch")
    np.testing.assert_allclose(c.y[:20], a.y[:20], rtol=1e-12)  # the field vectorised
    doc["sensors"]["faults"][0]["kind"] = "flaky"
    with pytest.raises(ScenarioError, match=r"'sensors\.faults\[0\]\.kind' must be one of nan"):
        parse(doc)


def test_in_shape_allows_position_and_scale_but_not_distortion() -> None:
    from zo_field.sim.metrics import in_shape, tracking_radius

    sc = scenario.load(scenario.builtin("lattice"))  # 19 agents, side 4
    slots = np.asarray(sc.formation.positions, dtype=np.float64)
    frames = np.stack([slots + 30.0, 0.7 * slots - 5.0, 0.4 * slots, slots.copy()])
    frames[3, 0] += 2.5  # one agent off its slot by more than half the side
    assert in_shape(frames, sc).tolist() == [True, True, False, False]
    assert tracking_radius(sc) == 4.0  # radius 8: the side is the larger
    big = parse(dict(sc.raw, formation={"shape": "lattice", "rings": 4, "side": 4.0}))
    assert tracking_radius(big) == pytest.approx(8.0)  # radius 16: its inner half
