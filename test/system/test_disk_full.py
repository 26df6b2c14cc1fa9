"""The disk fills up while the hub records: the run stops saying so, the bag is salvageable.

The run folder is on a small tmpfs that the test mounts (the machine runs tests as root)
and fills with another file once the run is under way, as another process would.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from zo_field import sim
from zo_field.bag.reader import read_run
from zo_field.bag.recorder import recover
from zo_field.world import scenario

from .conftest import LaunchedRun, alive, wait_for

DEFAULT = scenario.load(scenario.builtin("default"))


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 16 MiB tmpfs, unmounted at the end."""
    mount = tmp_path / "disk"
    mount.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root and mount(8)")
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m", "tmpfs", str(mount)], check=True)
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def test_a_full_disk_stops_the_run_with_a_salvageable_bag(small_disk: Path, domain: int,
                                                          tmp_path: Path) -> None:
    run = LaunchedRun(small_disk, "full", domain, ["--iterations", "1100", "--no-report"])
    try:
        wait_for(lambda: run.iteration() >= 20, 90, "iteration 20")
        free = shutil.disk_usage(small_disk).free
        with (small_disk / "filler").open("wb") as f:  # leave about 60 iterations of room
            f.write(b"\0" * (free - 512 * 1024))
        code = run.wait(timeout=120)
    finally:
        run.kill()
    assert code == 1, run.output
    assert "node hub exited with status 3" in run.output
    assert "the disk is full" in run.output and "zo-bag recover" in run.output
    assert not any(alive(p) for p in run.pids().values())
    got = recover(run.folder / "bag", tmp_path / "recovered")
    assert got.messages > 20 * 40
    rec = read_run(tmp_path / "recovered", DEFAULT.n, DEFAULT.dimension, DEFAULT.dt)
    whole = int(np.flatnonzero(np.isnan(rec.x).any(axis=(1, 2)))[0]) \
        if np.isnan(rec.x).any() else rec.x.shape[0]
    assert 20 < whole < 1100  # stopped early, with what was written up to then intact
    np.testing.assert_allclose(rec.x[:whole], sim.simulate(DEFAULT, iterations=whole - 1).x,
                               rtol=0, atol=1e-9)
