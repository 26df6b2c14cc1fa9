"""Runs started at the same moment on one machine: each its own domain and folder."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from zo_field import sim
from zo_field.bag.reader import read_run
from zo_field.bag.tools import info
from zo_field.world import scenario

from .conftest import LaunchedRun, alive

DEFAULT = scenario.load(scenario.builtin("default"))
ITERATIONS = 80


def _log_ends(folder: Path, lines: int = 8) -> dict[str, list[str]]:
    """The last lines of each node's log in a run folder."""
    return {f.stem: f.read_text(errors="replace").splitlines()[-lines:]
            for f in sorted((folder / "logs").glob("*.log"))}


@pytest.mark.parametrize("runs", [2, 4])
def test_default_runs_started_together_all_finish_with_correct_bags(tmp_path: Path,
                                                                    runs: int) -> None:
    # The same name and runs folder for all, and no --domain-id: the launchers must
    # choose distinct domains and distinct folders themselves.
    started = [LaunchedRun(tmp_path / "runs", "default", None,
                           ["--iterations", str(ITERATIONS), "--no-report"])
               for _ in range(runs)]
    try:
        codes = [run.wait(timeout=300) for run in started]
    finally:
        for run in started:
            run.kill()
    for run, code in zip(started, codes, strict=True):
        assert code == 0, run.output
    announced = [re.search(r"ROS_DOMAIN_ID=(\d+), output (\S+)", run.output)
                 for run in started]
    assert all(announced), [run.output for run in started]
    domains = {int(m.group(1)) for m in announced if m}
    folders = {Path(m.group(2)) for m in announced if m}
    assert len(domains) == runs and all(1 <= d <= 101 for d in domains)
    assert folders == {tmp_path / "runs" / ("default" if i == 0 else f"default-{i + 1}")
                       for i in range(runs)}
    expected = sim.simulate(DEFAULT, iterations=ITERATIONS).x
    said = {Path(m.group(2)): run.output for run, m in zip(started, announced, strict=True)
            if m}
    for folder in folders:
        bag = folder / "bag"
        with (bag / "bag.mcap").open("rb") as f:
            assert make_reader(f).get_summary() is not None  # closed, valid
        facts = info(bag)
        # Should a run stall, say where, shortest first (a cut message keeps the start):
        # the commands per agent, what the launcher said beyond its start, the first
        # faults; then each agent's topic counts and the ends of the logs.
        commands = {i: facts["agents"][str(i)]["cmd_vel"] for i in range(DEFAULT.n)}
        launcher = [line for line in said[folder].splitlines()
                    if line.startswith("zo-launch:") and "ROS_DOMAIN_ID=" not in line
                    and "attach the ros2 CLI" not in line]
        assert all(c == ITERATIONS for c in commands.values()), (
            f"{folder.name}: commands {commands}", launcher, facts["faults"][:5],
            facts["agents"], _log_ends(folder))
        # No run heard another's messages, and none acted on a neighbour timeout.
        assert not facts["faults"], (facts["faults"][:5], _log_ends(folder, 20))
        rec = read_run(bag, DEFAULT.n, DEFAULT.dimension, DEFAULT.dt)
        np.testing.assert_allclose(rec.x, expected, rtol=0, atol=1e-9)
    for folder in folders:
        pids = json.loads((folder / "pids.json").read_text())
        assert not any(alive(p) for p in pids.values())
