"""Several hosts: three network namespaces joined by veth links.

Namespace A holds the field, the hub and agents 0–2; B agents 3–4; C agents 5–6. They
reach each other only through a bridge in A and a veth link to each of B and C, with
subnet discovery plus an explicit peer list, never through localhost. The link to B is
cut for 5 s, then for longer than the DDS lease (about 20 s): the run goes on through the
timeouts and agents 3–4 rejoin when the link returns. The test creates and removes the
namespaces itself; it needs root and iproute2, and says so and skips without them.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader

from zo_field.bag.tools import info
from zo_field.launch.launcher import node_parameters, ros_env
from zo_field.world import scenario
from zo_msgs_py.status import STATUS_FILE, StatusReader

from .conftest import alive, wait_for

TAG = f"zo{os.getpid() % 10000}"
NS = {h: f"{TAG}{h}" for h in "abc"}
SUBNET = f"10.{200 + os.getpid() % 50}.{os.getpid() % 250}"
ADDR = {"a": f"{SUBNET}.1", "b": f"{SUBNET}.2", "c": f"{SUBNET}.3"}


def _ip(*args: str, ns: str | None = None) -> None:
    cmd = ["ip", *(["netns", "exec", ns, "ip"] if ns else []), *args]
    subprocess.run(cmd, check=True, capture_output=True, text=True)


def _cleanup() -> None:
    for ns in NS.values():
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)


@pytest.fixture
def hosts() -> Iterator[dict[str, str]]:
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("network namespaces need root and iproute2 (ip); not available here")
    try:
        for ns in NS.values():
            _ip("netns", "add", ns)
            _ip("link", "set", "lo", "up", ns=ns)
        _ip("link", "add", "br0", "type", "bridge", ns=NS["a"])
        _ip("addr", "add", f"{ADDR['a']}/24", "dev", "br0", ns=NS["a"])
        _ip("link", "set", "br0", "up", ns=NS["a"])
        for h in "bc":
            # veth pair: one end in A on the bridge, the other end in host h.
            _ip("link", "add", f"{TAG}{h}0", "type", "veth", "peer", "name", f"{TAG}{h}1")
            _ip("link", "set", f"{TAG}{h}0", "netns", NS["a"])
            _ip("link", "set", f"{TAG}{h}1", "netns", NS[h])
            _ip("link", "set", f"{TAG}{h}0", "master", "br0", ns=NS["a"])
            _ip("link", "set", f"{TAG}{h}0", "up", ns=NS["a"])
            _ip("addr", "add", f"{ADDR[h]}/24", "dev", f"{TAG}{h}1", ns=NS[h])
            _ip("link", "set", f"{TAG}{h}1", "up", ns=NS[h])
            _ip("route", "add", "224.0.0.0/4", "dev", f"{TAG}{h}1", ns=NS[h])
        _ip("route", "add", "224.0.0.0/4", "dev", "br0", ns=NS["a"])
    except subprocess.CalledProcessError as exc:
        _cleanup()
        pytest.skip(f"cannot create network namespaces here: {exc.stderr.strip()}")
    try:
        yield NS
    finally:
        _cleanup()


def _link(h: str, up: bool) -> None:
    _ip("link", "set", f"{TAG}{h}0", "up" if up else "down", ns=NS["a"])


def test_agents_on_three_hosts_survive_link_cuts(hosts: dict[str, str], tmp_path: Path) -> None:
    sc_path = scenario.builtin("default")
    sc = scenario.load(sc_path)
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(node_parameters(
        sc, sc_path, tmp_path / "bag", 1_000_000, command_timeout=1.0, neighbour_timeout=1.0,
        status_file=tmp_path / STATUS_FILE)))
    status = StatusReader(tmp_path / STATUS_FILE)
    peers = ";".join(ADDR.values())
    env = ros_env(90, "subnet", peers)
    ros = ["--ros-args", "--params-file", str(params)]
    plan = [("a", "field", ["zo_field.ros.field_node"]), ("a", "hub", ["zo_field.ros.hub"]),
            ("a", "agents_0-2", ["zo_agent.ros.node", "--ids", "0,1,2"]),
            ("b", "agents_3-4", ["zo_agent.ros.node", "--ids", "3,4"]),
            ("c", "agents_5-6", ["zo_agent.ros.node", "--ids", "5,6"])]
    procs: dict[str, subprocess.Popen[bytes]] = {}
    logs = {name: tmp_path / f"{name}.log" for _, name, _ in plan}
    try:
        for h, name, module in plan:
            with logs[name].open("wb") as log:
                procs[name] = subprocess.Popen(
                    ["ip", "netns", "exec", hosts[h], sys.executable, "-m", *module, *ros],
                    env=env, stdout=log, stderr=subprocess.STDOUT)

        def k() -> int:
            status.poll()
            return status.iteration()

        def hub_log() -> str:
            return logs["hub"].read_text()

        wait_for(lambda: k() >= 20, 90, "the run across three hosts to reach iteration 20")
        for cut in (5.0, 25.0):
            rejoined = hub_log().count("agent 3 is back")
            _link("b", up=False)
            k_cut = k()
            time.sleep(cut)  # the cut itself is the point of the test
            assert k() > k_cut, f"the run stopped during a {cut:g} s cut"
            _link("b", up=True)
            wait_for(lambda before=rejoined: hub_log().count("agent 3 is back") > before, 60,
                     f"agents 3-4 to rejoin after a {cut:g} s cut")
            k_back = k()  # let the run go on, so the hub has recorded the rejoin
            wait_for(lambda k_back=k_back: k() >= k_back + 10, 60, "10 more iterations")
            assert all(p.poll() is None for p in procs.values()), "a node died"
        absent = {int(a) for group in re.findall(r"no command from agents \[([\d, ]*)\]",
                                                 hub_log()) for a in group.split(",") if a}
        assert {3, 4} <= absent, absent  # the cut-off agents were held, maybe one at a time
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and any(p.poll() is None for p in procs.values()):
            time.sleep(0.1)
        for p in procs.values():
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)
    assert not any(alive(p.pid) for p in procs.values())
    with (tmp_path / "bag" / "bag.mcap").open("rb") as f:
        assert make_reader(f).get_summary() is not None
    faults = info(tmp_path / "bag")["faults"]
    assert sum("agent 3 is back" in e for e in faults) >= 2
