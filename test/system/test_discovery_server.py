"""``zo-launch --discovery server``: the nodes discover each other through a Fast DDS
discovery server the launcher starts and stops; the run equals the simulator, and a tool
with the run's ros_env.sh (a super client) sees the whole graph."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from zo_field import sim
from zo_field.bag.reader import read_run
from zo_field.launch.settle import SETTLE_CORES, SETTLE_WINDOW
from zo_field.world import scenario
from zo_msgs_py import topics
from zo_msgs_py.status import STATUS_FILE, read_status

from .conftest import alive, wait_for

DEFAULT = scenario.load(scenario.builtin("default"))

#: A tool in its own process, with exactly the variables of ros_env.sh: the graph it sees.
PROBE = """
import json, sys, time
import rclpy
from rclpy.node import Node
rclpy.init()
node = Node("probe")
want, want_nodes = (set(json.loads(a)) for a in sys.argv[1:3])
deadline = time.monotonic() + 30
seen, nodes = set(), set()
while time.monotonic() < deadline and not (want <= seen and want_nodes <= nodes):
    rclpy.spin_once(node, timeout_sec=0.1)
    seen = {name for name, _ in node.get_topic_names_and_types()}
    nodes = {f"{ns.rstrip('/')}/{n}" for n, ns in node.get_node_names_and_namespaces()}
print(json.dumps({"topics": sorted(seen), "nodes": sorted(nodes)}))
node.destroy_node()
rclpy.try_shutdown()
"""


def _attach_env(folder: Path) -> dict[str, str]:
    """The environment a shell gets from the run's ros_env.sh."""
    env = dict(os.environ)
    for line in (folder / "ros_env.sh").read_text().splitlines():
        if m := re.fullmatch(r"export (\w+)=(.*)", line):
            env[m.group(1)] = m.group(2)
        elif m := re.fullmatch(r"unset (\w+)", line):
            env.pop(m.group(1), None)
    return env


def _server_pids(port: str) -> list[int]:
    out = []
    for proc in Path("/proc").glob("[0-9]*"):
        try:
            cmd = (proc / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if any(b"fast-discovery-server" in c for c in cmd) and port.encode() in cmd:
            out.append(int(proc.name))
    return out


def _environ(pid: int) -> dict[str, str]:
    raw = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    return dict(e.decode().split("=", 1) for e in raw if b"=" in e)


@pytest.mark.parametrize("fork", [False, True], ids=["cold", "forked"])
def test_a_run_through_a_discovery_server_equals_the_simulator(launched, fork: bool) -> None:
    """Forked, the fork server is started before the discovery server, with its address
    (chosen first): every node is its client all the same."""
    k_total = 150
    run = launched("--discovery", "server", "--iterations", str(k_total), "--no-report",
                   *(["--fork-server"] if fork else []), name="served")
    wait_for(lambda: run.iteration() >= 1, 90, "the run to begin")
    environs = {name: _environ(pid) for name, pid in run.pids().items()}
    assert run.wait(timeout=180) == 0, run.output
    m = re.search(r"discovery server on 127\.0\.0\.1:(\d+)", run.output)
    assert m, run.output
    for name, env in environs.items():
        assert env.get("ROS_DISCOVERY_SERVER") == f"127.0.0.1:{m.group(1)}", name
    assert not _server_pids(m.group(1)), "the discovery server outlived its run"
    assert not any(alive(p) for p in run.pids().values())
    rec = read_run(run.folder / "bag", DEFAULT.n, DEFAULT.dimension, DEFAULT.dt)
    assert rec.iterations == k_total
    ref = sim.simulate(DEFAULT, iterations=k_total)
    np.testing.assert_array_equal(rec.x, ref.x)  # bit for bit, as with simple discovery


def test_with_settle_iteration_0_waits_for_the_processes_to_go_quiet(launched) -> None:
    """``--settle on`` (by default from 100 node processes): the hub says ready, the
    launcher samples the node processes and the discovery server until they are quiet,
    makes the start gate, and only then does iteration 0 begin; the run is the same."""
    k_total = 60
    run = launched("--discovery", "server", "--iterations", str(k_total), "--no-report",
                   "--settle", "on", name="settled")
    assert run.wait(timeout=180) == 0, run.output
    m = re.search(r"discovery has settled (\d+\.\d) s after every node was ready \(the node "
                  r"processes used (\d+\.\d+) cores over the last 1 s\)", run.output)
    assert m, run.output
    assert float(m.group(2)) < SETTLE_CORES
    events = read_status(run.folder / STATUS_FILE)
    names = [e["event"] for e in events]
    assert names.index("ready") < names.index("started")
    ready = next(e for e in events if e["event"] == "ready")
    started = next(e for e in events if e["event"] == "started")
    assert started["time"] - ready["time"] >= SETTLE_WINDOW  # a whole window of samples
    assert (run.folder / "start_gate").exists()
    rec = read_run(run.folder / "bag", DEFAULT.n, DEFAULT.dimension, DEFAULT.dt)
    np.testing.assert_array_equal(rec.x, sim.simulate(DEFAULT, iterations=k_total).x)


def test_the_ros2_cli_env_of_a_served_run_sees_every_node_and_topic(launched) -> None:
    run = launched("--discovery", "server", "--iterations", "1000000", "--no-report",
                   name="long")
    wait_for(lambda: run.iteration() >= 10, 90, "the run to reach iteration 10")
    env = _attach_env(run.folder)
    assert env["ROS_SUPER_CLIENT"] == "TRUE" and env["ROS_DISCOVERY_SERVER"].startswith(
        "127.0.0.1:")
    want = [topics.pose(0), topics.command(DEFAULT.n - 1), topics.telemetry(3),
            topics.measurement(2), topics.CLOCK]
    expected_nodes = ["/field", "/hub", *(topics.agent_node_fqn(i) for i in range(DEFAULT.n))]
    res = subprocess.run([sys.executable, "-c", PROBE, json.dumps(want),
                          json.dumps(expected_nodes)], env=env, capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stderr[-2000:]
    seen = json.loads(res.stdout.strip().splitlines()[-1])
    assert set(want) <= set(seen["topics"]), seen
    assert set(expected_nodes) <= set(seen["nodes"]), seen["nodes"]
    run.proc.send_signal(signal.SIGINT)
    assert run.wait(timeout=60) in (0, 130), run.output
    port = env["ROS_DISCOVERY_SERVER"].rsplit(":", 1)[1]
    assert not _server_pids(port), "the discovery server outlived its run"
