"""zo-sweep: the grid, the verdicts, skipping what is done, refusing bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from zo_field.analysis import sweep
from zo_field.world.scenario import ScenarioError


def test_grid_reads_each_axis_as_a_yaml_list() -> None:
    got = sweep.grid(["formation.rings=2,3", "initial.low=[-30,-30],[-80,-80]"])
    assert got == [("formation.rings=2", "initial.low=[-30, -30]"),
                   ("formation.rings=2", "initial.low=[-80, -80]"),
                   ("formation.rings=3", "initial.low=[-30, -30]"),
                   ("formation.rings=3", "initial.low=[-80, -80]")]
    assert sweep.grid([]) == [()]
    with pytest.raises(ScenarioError, match="KEY=V1,V2"):
        sweep.grid(["rings"])
    with pytest.raises(ScenarioError, match="not YAML"):
        sweep.grid(["a=[1,"])


def _row(seed: int, method: str, error: float, **kw: object) -> dict[str, object]:
    row = {"settings": [], "seed": seed, "method": method, "n": 7, "r_safe": 1.0,
           "mean_error": error, "in_shape_at": 10, "tracking_at": 100,
           "min_pairwise_distance": 1.5, "bound_certified_fraction": 1.0,
           "error_to_shape": 0.8}
    row.update(kw)
    return row


def test_a_combination_succeeds_only_when_every_seed_does() -> None:
    rows = [_row(0, "paper", 50.0), _row(0, "no_formation", 800.0),
            _row(1, "paper", 60.0), _row(1, "no_formation", 900.0)]
    (paper,) = [e for e in sweep.summarise(rows) if e["method"] == "paper"]
    assert paper["success"] and paper["worst_error_to_no_formation"] == pytest.approx(60 / 900)
    for bad in ({"tracking_at": None}, {"in_shape_at": None}, {"min_pairwise_distance": 0.9},
                {"error_to_shape": 1.6}, {"mean_error": 1000.0}):
        rows2 = [*rows[:2], _row(1, "paper", 60.0, **bad), rows[3]]
        (e,) = [e for e in sweep.summarise(rows2) if e["method"] == "paper"]
        assert not e["success"], bad


def test_a_small_sweep_runs_writes_its_table_and_skips_what_is_done(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["--seeds", "2", "--iterations", "150", "--set", "algorithm.c=50,100",
            "--no-certify", "--jobs", "2", "--out", str(tmp_path)]
    assert sweep.main(args) == 0
    assert len(list((tmp_path / "runs").glob("*.json"))) == 2 * 2 * 2
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert {tuple(e["settings"]) for e in summary["combinations"]} == {
        ("algorithm.c=50",), ("algorithm.c=100",)}
    assert "| algorithm.c=50 | paper | 7 | 2 |" in (tmp_path / "table.md").read_text()
    capsys.readouterr()
    assert sweep.main(args) == 0
    assert "8/8 runs (8 already done)" in capsys.readouterr().out


@pytest.mark.parametrize(("args", "message"), [
    (["--seeds", "0"], "--seeds must be ≥ 1, got 0"),
    (["--methods", "magic"], "unknown method 'magic'"),
    (["--set", "algorithm.c=-1"], "'algorithm.c' must be > 0"),
    (["no_such_file.yaml"], "no_such_file.yaml"),
])
def test_bad_input_is_refused_before_anything_runs(tmp_path: Path, args: list[str],
                                                   message: str,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    assert sweep.main([*args, "--out", str(tmp_path / "out")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
