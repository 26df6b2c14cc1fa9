"""Bad scenario files at the command line: exit status 2, one line naming key and value.

The mutation test takes valid scenario documents, breaks them at random (a value replaced
by any YAML value, a key removed or added) and runs ``zo-sim`` and ``zo-launch --check``
in this process: each must return 0 or 2, never raise, and both must agree.
"""

from __future__ import annotations

import copy
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from zo_field.analysis.cli import sim_main
from zo_field.launch.launcher import main as launch_main
from zo_field.world import scenario

DEFAULT: dict[str, Any] = yaml.safe_load(scenario.builtin("default").read_text())
VALID: list[dict[str, Any]] = [
    DEFAULT,
    {"name": "tetra", "dimension": 3, "iterations": 20,
     "formation": {"shape": "tetrahedron", "side": 4.0},
     "field": {"kind": "quadratic", "Q": [[2, 0, 0], [0, 3, 0], [0, 0, 4]],
               "path": {"kind": "line", "start": [0, 0, 0], "direction": [1, 0, 0],
                        "speed": 0.05}},
     "initial": {"kind": "random_box", "low": [-20, -20, -20], "high": [-10, -10, -10]}},
    {"name": "plume", "dimension": 2, "iterations": 20,
     "formation": {"shape": "custom", "positions": [[0, 0], [4, 0], [0, 4], [4, 4]],
                   "edges": [[0, 1], [0, 2], [1, 3], [2, 3], [0, 3]]},
     "field": {"kind": "plume", "path": {"kind": "waypoints", "waypoints": [[0, 0], [20, 0]],
                                        "speed": 0.05, "loop": True}},
     "algorithm": {"c": 50.0, "sensing_radius": 5.0},
     "initial": {"kind": "given", "positions": [[-10, -10], [-6, -10], [-10, -6], [-6, -6]]}},
]
for _doc in VALID:
    scenario.parse(_doc)  # the starting points are valid

_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(), st.floats(),
              st.sampled_from([1e200, -1e200, 1e-300, 5e-324, 2**63, 10**11, 0, -1, 1e7]),
              st.text(max_size=8), st.sampled_from(["1e200", "1e-3", ".inf", "nan", "lattice",
                                                     "circle", "given", "x" * 500])),
    lambda inner: st.one_of(st.lists(inner, max_size=4),
                            st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=8,
)


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every key path and list index path of a document."""
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, (*prefix, i))
    return out


@st.composite
def mutated(draw: st.DrawFn) -> dict[str, Any]:
    doc = copy.deepcopy(draw(st.sampled_from(VALID)))
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(doc)
        if not paths:
            break
        *parents, last = draw(st.sampled_from(paths))
        node = doc
        for p in parents:
            node = node[p]
        op = draw(st.sampled_from(["replace", "replace", "delete", "add"]))
        if op == "replace":
            node[last] = draw(_values)
        elif op == "delete":
            del node[last]
        elif isinstance(node, dict):
            node[draw(st.text(min_size=1, max_size=6))] = draw(_values)
        else:
            node.append(draw(_values))
    return doc


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.data_too_large,
                                                                 HealthCheck.function_scoped_fixture])
@given(doc=mutated())
def test_mutated_scenarios_exit_0_or_2_and_both_tools_agree(tmp_path_factory, capsys,
                                                             doc: dict[str, Any]) -> None:
    tmp = tmp_path_factory.mktemp("fuzz")
    path = tmp / "s.yaml"
    path.write_text(yaml.safe_dump(doc, allow_unicode=True))
    t0 = time.monotonic()
    launched = launch_main([str(path), "--check", "--iterations", "2",
                            "--runs-dir", str(tmp / "runs")])
    assert time.monotonic() - t0 < 2.0
    simulated = sim_main([str(path), "--iterations", "2", "--out", str(tmp / "sim")])
    err = capsys.readouterr().err
    assert launched in (0, 2) and simulated in (0, 2)
    assert launched == simulated, err
    assert not (tmp / "runs").exists()  # --check starts nothing and writes nothing
    if launched == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 2 and lines[0].startswith("zo-launch: ")
        assert lines[1].startswith("zo-sim: ") and len(lines[1]) < 400, lines


def _write(tmp: Path, content: bytes | dict[str, Any]) -> Path:
    path = tmp / "s.yaml"
    path.write_bytes(content if isinstance(content, bytes) else yaml.safe_dump(content).encode())
    return path


def _lattice_in(box: float) -> dict[str, Any]:
    doc = copy.deepcopy(DEFAULT)
    doc["formation"] = {"shape": "lattice", "rings": 10, "side": 4.0}  # 331 agents
    doc["initial"] = {"kind": "random_box", "low": [0, 0], "high": [box, box]}
    return doc


@pytest.mark.parametrize(("content", "message"), [
    (b"\x00\x01\x02\xff binary", "is binary (a NUL byte at offset 0)"),
    (b"name: \xff\xfe\n", "is not UTF-8 text (byte 0xff at offset 6)"),
    (b"name: [default\n", "is not valid YAML at line 2, column 1"),
    (b"- just\n- a list\n", "a scenario document must be a mapping, got ['just', 'a list']"),
    ({**DEFAULT, "iterations": 100_000_000_000}, "runs past the largest ROS stamp"),
    ({**DEFAULT, "iterations": 1_000_000_000}, "needs about 1.83 TiB of memory"),
    ({**DEFAULT, "name": "x" * 5000}, "'name' must be a name of at most 100 letters"),
    ({**DEFAULT, "dt": 1e-12}, "'dt' must be in [1e-06, 3600] seconds, got 1e-12"),
    ({**DEFAULT, "algorithm": {"c": 1e-300}}, "'algorithm.c' must be at least 1e-09"),
    ({**DEFAULT, "algorithm": {"lambda0": 1e200}}, "of magnitude at most 1e+09, got 1e+200"),
    ({**DEFAULT, "formation": {"shape": "hexagon", "side": 1e8}}, "at most 1e+06 fit"),
    (_lattice_in(10.0), "cannot place 331 agents 1.5 apart in the box [0.0, 0.0]..[10.0, 10.0]"),
    (_lattice_in(31.0), "cannot place 331 agents 1.5 apart"),
])
@pytest.mark.parametrize("tool", ["zo-sim", "zo-launch"])
def test_bad_files_are_refused_in_one_line_without_traceback(tmp_path: Path, tool: str,
                                                             content: bytes | dict[str, Any],
                                                             message: str) -> None:
    path = _write(tmp_path, content)
    entry = ("zo_field.analysis.cli import sim_main" if tool == "zo-sim"
             else "zo_field.launch.launcher import main")
    code = f"import sys; from {entry} as m; sys.exit(m(sys.argv[1:]))"
    proc = subprocess.run([sys.executable, "-c", code, str(path), "--runs-dir"
                           if tool == "zo-launch" else "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert message in lines[0]
    assert len(lines[0]) < 300
    assert not (tmp_path / "out").exists()


def test_yaml_numbers_with_exponents_are_numbers(tmp_path: Path) -> None:
    text = scenario.builtin("default").read_text().replace("c: 100.0", "c: 1e2")
    text = text.replace("min_separation: 1.5", "min_separation: 15e-1")
    sc = scenario.load(_write(tmp_path, text.encode()))
    assert sc.agent.c == 100.0
    assert scenario.read_document(_write(tmp_path, b"a: 1e-3\nb: 1E+2\nc: '1e2'\n")) == {
        "a": 0.001, "b": 100.0, "c": "1e2"}


def test_placement_that_cannot_succeed_is_refused_within_its_time_limit() -> None:
    t0 = time.monotonic()
    with pytest.raises(scenario.ScenarioError, match="placed"):
        scenario.parse(_lattice_in(31.0))
    assert time.monotonic() - t0 < scenario.PLACEMENT_SECONDS + 1.0


def test_a_run_too_large_for_the_disk_is_refused(tmp_path: Path, monkeypatch) -> None:
    sc = scenario.parse(DEFAULT)
    scenario.check_resources(sc, bag_dir=tmp_path / "runs")  # plenty of room here
    monkeypatch.setattr(scenario, "BAG_BYTES_PER_AGENT_ITERATION", 2**50)
    with pytest.raises(scenario.ScenarioError, match=r"'iterations' = 3000 .* free"):
        scenario.check_resources(sc, bag_dir=tmp_path / "runs")


def test_set_overrides_one_value_validated_like_the_file(tmp_path: Path, capsys) -> None:
    doc = scenario.apply_overrides(DEFAULT, ["algorithm.c=1e-3", "formation.shape=hexagon",
                                             "field.path.speed=0.1", "new.section.key=[1, 2]"])
    assert doc["algorithm"]["c"] == 0.001 and doc["formation"]["shape"] == "hexagon"
    assert doc["field"]["path"]["speed"] == 0.1 and doc["new"] == {"section": {"key": [1, 2]}}
    assert DEFAULT["algorithm"]["c"] == 100.0  # a copy: the original is untouched
    for bad, message in [("algorithm.c", "--set expects KEY=VALUE"),
                         ("=3", "--set expects KEY=VALUE"),
                         ("name.x=1", "scenario key 'name' is not a mapping")]:
        with pytest.raises(scenario.ScenarioError, match=message):
            scenario.apply_overrides(DEFAULT, [bad])
    assert launch_main(["--check", "--set", "formation.shape=hexagon",
                        "--runs-dir", str(tmp_path / "runs")]) == 0
    assert "6 agents" in capsys.readouterr().out
    assert launch_main(["--check", "--set", "algorithm.c=-1",
                        "--runs-dir", str(tmp_path / "runs")]) == 2
    assert "scenario key 'algorithm.c' must be > 0, got -1" in capsys.readouterr().err
    assert sim_main(["--set", "algorithm.c=50", "--set", "seed=3", "--iterations", "5",
                     "--out", str(tmp_path / "sim")]) == 0
    assert sim_main(["--set", "colour=red", "--out", str(tmp_path / "sim2")]) == 2
    assert "unknown scenario key 'colour'" in capsys.readouterr().err


def test_reproduce_takes_set_too(tmp_path: Path, capsys) -> None:
    from zo_field.analysis.cli import reproduce_main
    assert reproduce_main(["--seeds", "1", "--iterations", "20", "--methods", "paper",
                           "--set", "formation.shape=hexagon", "--out", str(tmp_path)]) == 0
    assert reproduce_main(["--set", "algorithm.c=0", "--out", str(tmp_path / "x")]) == 2
    assert "'algorithm.c' must be > 0, got 0" in capsys.readouterr().err
    assert reproduce_main(["--jobs", "0", "--out", str(tmp_path / "y")]) == 2
    assert "--jobs must be ≥ 1, got 0" in capsys.readouterr().err
