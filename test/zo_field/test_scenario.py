"""Scenario files: the default loads; a bad file is refused naming the key and value."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from zo_field.world import scenario
from zo_field.world.scenario import ScenarioError, parse

DEFAULT: dict[str, Any] = yaml.safe_load(scenario.builtin("default").read_text())


def _with(path: str, value: Any) -> dict[str, Any]:
    doc = copy.deepcopy(DEFAULT)
    *parents, last = path.split(".")
    node = doc
    for p in parents:
        node = node.setdefault(p, {})
    if value is _DELETE:
        del node[last]
    else:
        node[last] = value
    return doc


_DELETE = object()


def test_default_scenario_is_the_papers_setting() -> None:
    sc = scenario.load(scenario.builtin("default"))
    assert (sc.n, sc.dimension, sc.iterations) == (7, 2, 3000)
    assert sc.agent.lipschitz == pytest.approx(11.92, abs=0.01)
    assert sc.agent.lipschitz_phi == pytest.approx(14.0)  # 2 λ_max of the 7-agent Laplacian
    assert sc.initial.shape == (7, 2)
    dist = np.linalg.norm(sc.initial[:, None] - sc.initial[None], axis=2)
    assert np.min(dist[~np.eye(7, dtype=bool)]) >= 1.5


def test_initial_positions_are_seeded() -> None:
    a, b = parse(_with("seed", 3)), parse(_with("seed", 3))
    c = parse(_with("seed", 4))
    assert np.array_equal(a.initial, b.initial) and not np.array_equal(a.initial, c.initial)


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        ("colour", "red", "unknown scenario key 'colour'"),
        ("field.path.colour", 1, "unknown scenario key 'field.path.colour'"),
        ("iterations", "many", "'iterations' must be an integer, got 'many'"),
        ("iterations", 0, "'iterations' must be ≥ 1, got 0"),
        ("dimension", 4, "'dimension' must be 2 or 3, got 4"),
        ("seed", -1, "'seed' must be ≥ 0, got -1"),
        ("agents", 6, "'agents' = 6 but formation 'hexagon_centre' has 7 agents"),
        ("field.Q", [[1.0, 0.0], [0.0, -2.0]], "positive definite"),
        ("field.Q", [[1.0, 0.0, 0.0]], r"'field.Q' must be 2×2"),
        ("field.kind", "cubic",
         "'field.kind' must be one of quadratic, sinusoidal, plume, got 'cubic'"),
        ("field.path.radius", -10.0, "'field.path.radius' must be > 0, got -10.0"),
        ("field.path.speed", -0.05, "'field.path.speed' must be ≥ 0, got -0.05"),
        ("algorithm.c", -100.0, "'algorithm.c' must be > 0, got -100.0"),
        ("algorithm.lambda0", 2.0, r"'algorithm.lambda0' must be in \[0, 1\], got 2.0"),
        ("algorithm.r_safe", True, "'algorithm.r_safe' must be a number, got True"),
        ("algorithm.step_fraction", 0.6, r"'algorithm.step_fraction' must be in \[0, 0.5\)"),
        ("algorithm.sensing_radius", 0.5, "sensing_radius 0.5 must exceed r_safe"),
        ("algorithm.sigma", "cube", "'algorithm.sigma' must be one of"),
        ("formation.shape", "pentagon", "'formation.shape' must be one of"),
        ("formation.shape", "tetrahedron", "is a 3-D formation but dimension is 2"),
        ("initial.low", [0.0], "'initial.low' must have 2 entries"),
        ("initial.high", [-40.0, -40.0], "'initial.high' must exceed low"),
        ("initial.kind", "given", "'initial.positions' is required"),
        ("name", "a b", "'name' must be a name of at most 100 letters"),
        ("formation", _DELETE, "'formation' is required"),
    ],
)
def test_bad_values_are_refused_naming_key_and_value(path: str, value: Any, message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        parse(_with(path, value))


def test_custom_formation_errors_name_the_agent() -> None:
    doc = _with("formation", {"shape": "custom", "positions": [[0, 0], [4, 0], [8, 0]],
                              "edges": [[0, 1], [1, 2], [0, 2]]})
    with pytest.raises(ScenarioError, match=r"formation.*agent 0's desired neighbour directions"):
        parse(doc)
    doc = _with("formation", {"shape": "custom", "positions": [[0, 0], [4, 0], [0, 4], [9, 9]],
                              "edges": [[0, 1], [1, 2], [0, 2]]})
    with pytest.raises(ScenarioError, match="agent 3 has 0 neighbours"):
        parse(doc)


def test_given_initial_positions_must_match_n() -> None:
    with pytest.raises(ScenarioError, match=r"'initial.positions' must be 7×2"):
        parse(_with("initial", {"kind": "given", "positions": [[0.0, 0.0]]}))


def test_load_reports_missing_and_malformed_files(tmp_path) -> None:
    with pytest.raises(ScenarioError, match="cannot read scenario file"):
        scenario.load(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(ScenarioError, match="is not valid YAML"):
        scenario.load(bad)


_leaves = st.recursive(
    st.none() | st.booleans() | st.integers(-5, 5) | st.floats(allow_nan=True)
    | st.text(max_size=3),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=3), inner,
                                                                  max_size=2),
    max_leaves=6,
)
_paths = st.sampled_from([
    "name", "dimension", "seed", "iterations", "dt", "agents", "formation", "formation.shape",
    "formation.side", "field", "field.Q", "field.kind", "field.path", "field.path.speed",
    "field.path.centre", "algorithm", "algorithm.c", "algorithm.lambda0", "algorithm.r_safe",
    "initial", "initial.low", "initial.min_separation", "extra",
])


@given(path=_paths, value=_leaves)
def test_any_mutation_is_accepted_or_refused_with_scenario_error(path: str, value: Any) -> None:
    try:
        parse(_with(path, value))
    except ScenarioError as exc:
        assert "scenario" in str(exc)


def test_replace_derives_a_validated_variant_without_reparsing() -> None:
    base = scenario.load(scenario.builtin("default"))
    same_seed = base.replace(iterations=10, name="short")
    assert (same_seed.iterations, same_seed.name) == (10, "short")
    assert same_seed.initial is base.initial and same_seed.field is base.field
    other = base.replace(seed=3)
    doc = dict(base.raw, seed=3)
    np.testing.assert_array_equal(other.initial, scenario.parse(doc).initial)
    assert not np.array_equal(other.initial, base.initial)
    with pytest.raises(scenario.ScenarioError, match="'iterations' must be ≥ 1, got 0"):
        base.replace(iterations=0)
    with pytest.raises(scenario.ScenarioError, match="'formation' cannot be replaced"):
        base.replace(formation={})


def test_nearest_assignment_matches_start_positions_to_slots() -> None:
    import itertools

    doc = yaml.safe_load(scenario.builtin("default").read_text())
    base = scenario.parse(doc)
    doc["initial"]["assign"] = "nearest"
    near = scenario.parse(doc)
    # The same start positions, given to the agents in another order ...
    assert sorted(map(tuple, near.initial.tolist())) == sorted(map(tuple, base.initial.tolist()))
    slots = np.asarray(near.formation.positions)
    target = slots - slots.mean(axis=0) + near.initial.mean(axis=0)

    def cost(start: np.ndarray) -> float:
        return float(np.sum((target - start) ** 2))

    # ... the order of least total squared distance to the slots (brute force over 7!).
    best = min(cost(base.initial[list(p)]) for p in itertools.permutations(range(base.n)))
    assert cost(near.initial) == pytest.approx(best)
    assert cost(near.initial) < cost(base.initial)
    # A formation given reversed is put back in slot order.
    doc["initial"] = {"kind": "given", "positions": (slots[::-1] + 50).tolist(),
                      "assign": "nearest"}
    np.testing.assert_allclose(scenario.parse(doc).initial, slots + 50)
    doc["initial"]["assign"] = "closest"
    with pytest.raises(ScenarioError, match=r"'initial\.assign' must be one of index, nearest"):
        scenario.parse(doc)
