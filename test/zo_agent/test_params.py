"""The parameter table: one row per constant, and everything derived from it agrees."""

from __future__ import annotations

import copy
from typing import Any

import pytest
import yaml

from zo_agent import AgentParams
from zo_agent.core.params import BY_NAME, PARAMETERS
from zo_field.world import scenario

DEFAULT: dict[str, Any] = yaml.safe_load(scenario.builtin("default").read_text())


def test_every_row_sets_a_distinct_field_and_round_trips() -> None:
    assert len({p.attr for p in PARAMETERS}) == len(PARAMETERS) == len(BY_NAME)
    params = scenario.parse(DEFAULT).agent
    assert AgentParams.from_values(params.values()) == params
    for p in PARAMETERS:
        if p.default is not None:
            assert p.problem(p.default) is None, p.name


@pytest.mark.parametrize("p", PARAMETERS, ids=lambda p: p.name)
def test_scenario_and_agent_refuse_the_same_values(p: Any) -> None:
    bad = {float: [-1.0, float("nan"), 1e12], bool: [1], str: ["none", 3]}[p.kind]
    if p.kind is float and p.high is not None:
        bad.append(p.high + (0.0 if p.open_high else 0.25))
    values = AgentParams(lipschitz=1.0, lipschitz_phi=1.0).values()
    for v in bad:
        doc = copy.deepcopy(DEFAULT)
        doc["algorithm"][p.name] = v
        with pytest.raises(scenario.ScenarioError, match=f"'algorithm.{p.name}'"):
            scenario.parse(doc)
        with pytest.raises(ValueError, match=f"agent parameter {p.name} "):
            AgentParams.from_values({**values, p.name: v})


def test_the_scenario_knows_exactly_the_table() -> None:
    doc = copy.deepcopy(DEFAULT)
    doc["algorithm"]["not_a_parameter"] = 1.0
    with pytest.raises(scenario.ScenarioError) as exc:
        scenario.parse(doc)
    for p in PARAMETERS:
        assert p.name in str(exc.value)


def test_missing_and_unknown_names_are_refused() -> None:
    values = dict(AgentParams(lipschitz=1.0, lipschitz_phi=1.0).values())
    del values["c"]
    with pytest.raises(ValueError, match=r"missing \['c'\]"):
        AgentParams.from_values(values)
    with pytest.raises(ValueError, match=r"unknown \['x'\]"):
        AgentParams.from_values({**values, "c": 1.0, "x": 1})


def test_the_ros_graph_doc_lists_every_parameter_with_its_range() -> None:
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "docs" / "ros_graph.md").read_text()
    for p in PARAMETERS:
        assert f"| `{p.name}` |" in doc and f"| {p.why} | {'yes' if p.runtime else 'read-only'} |" \
            in doc.split(f"| `{p.name}` |")[1].splitlines()[0], p.name
