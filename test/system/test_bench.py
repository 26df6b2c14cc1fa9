"""The benchmark's middleware probes run over real processes and DDS.

They print figures, so nothing here checks a speed: only that the ring closes, that a
burst of several messages per hop completes rounds, that the skeleton of the lockstep
graph completes its iterations in every node, and that bad arguments are refused.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from bench import suite as bench


@pytest.mark.parametrize(("roles", "fan"), [(3, 1), (2, 4)])
def test_ring_completes_rounds(monkeypatch: pytest.MonkeyPatch, domain: int, roles: int,
                               fan: int) -> None:
    monkeypatch.setattr(bench, "DOMAIN", domain)
    rate, cpu_per_delivery = bench.ring(roles, "events", seconds=0.5, fan=fan)
    assert rate > 0.0
    assert 0.0 < cpu_per_delivery < 0.5  # seconds: some CPU, and not absurd


@pytest.mark.parametrize("args", [["0", "1", "1"], ["2", "2", "1"], ["0", "3", "1", "0"]])
def test_ring_refuses_bad_arguments(args: list[str]) -> None:
    res = subprocess.run([sys.executable, "-m", "bench.ring", *args],
                         capture_output=True, text=True, timeout=60,
                         env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"))
    assert res.returncode == 2
    assert f"role {args[0]}, {args[1]} roles" in res.stderr


def test_thread_accounting_of_this_process() -> None:
    total, dds, switches = bench._threads(os.getpid())
    assert total > 0.0
    assert 0.0 <= dds <= total
    assert switches >= 0


def test_skeleton_runs_the_lockstep_graph(monkeypatch: pytest.MonkeyPatch, domain: int) -> None:
    monkeypatch.setattr(bench, "DOMAIN", domain)
    # skeleton() raises unless every node answered all iterations.
    rate, cpu_ms = bench.skeleton("events", iterations=50)
    assert rate > 0.0
    assert cpu_ms > 0.0


def test_skeleton_refuses_a_bad_role() -> None:
    res = subprocess.run([sys.executable, "-m", "bench.skeleton", "agent_7", "10"],
                         capture_output=True, text=True, timeout=60,
                         env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"))
    assert res.returncode == 2
    assert "'agent_7'" in res.stderr
