"""The fork server's preparation before it forks (its forks are tested with real nodes in
test/system: test_distributed.py, test_faults.py)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from zo_field.launch.forkserver import ForkServer
from zo_msgs_py import topics

CODE = """
import importlib, json
from zo_field.launch import forkserver
from zo_msgs_py import convert, topics
for m in forkserver.NODE_MODULES:
    importlib.import_module(m)
from geometry_msgs.msg import PointStamped
from rcl_interfaces.srv import GetParameters
def state():
    return [PointStamped.__class__._TYPE_SUPPORT is None,
            GetParameters.__class__._TYPE_SUPPORT is None,
            sorted(t for t in topics.TOPIC_TYPES if t in convert.TYPESTORE.cache)]
before = state()
first = forkserver.load_message_support()
after = state()
import inspect
from zo_msgs_py import runtime
mapped = lambda: inspect.getabsfile(runtime) in inspect.modulesbyfile
files = [mapped(), forkserver.prime_caller_lookup(), mapped()]
print(json.dumps([before, first, after, forkserver.load_message_support(), files]))
"""


def test_the_server_loads_every_type_support_and_codec_before_it_forks() -> None:
    out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True,
                         timeout=120, check=True)
    before, first, after, again, files = json.loads(out.stdout.strip().splitlines()[-1])
    assert before[:2] == [True, True]  # imported, not loaded: a node would load them
    assert first > 20 and again == 0  # loaded once, all of them
    assert after == [False, False, sorted(topics.TOPIC_TYPES)]
    # rclpy's logger looks its callers' files up there: mapped before any child logs.
    mapped_before, count, mapped_after = files
    assert not mapped_before and mapped_after and count > 500


def test_the_server_says_when_it_is_prepared() -> None:
    server = ForkServer(dict(os.environ))
    try:
        prepared = server.wait_prepared()
        assert 0.0 <= prepared["step_s"] <= prepared["prepared"]
        assert server.wait_prepared() is prepared  # said once, kept
    finally:
        server.close()
    assert server.proc.returncode == 0


def test_a_server_that_dies_before_it_is_prepared_is_an_error() -> None:
    server = ForkServer(dict(os.environ))
    server.proc.send_signal(signal.SIGKILL)  # its imports take a second or more
    try:
        with pytest.raises(RuntimeError, match="exited with status -9 before it was ready"):
            server.wait_prepared()
        with pytest.raises(RuntimeError, match="before it was ready"):
            server.spawn("zo_agent.ros.node", [], Path(os.devnull))
    finally:
        server.close()


PROBE = """
import os, threading

def main(argv):
    seen = []
    t = threading.Thread(target=lambda: seen.append(os.getpriority(os.PRIO_PROCESS, 0)))
    t.start(); t.join()
    print(os.getpriority(os.PRIO_PROCESS, 0), seen[0], flush=True)
    return 0
"""


def test_a_forked_node_and_its_threads_run_at_the_nice_value_asked_for(tmp_path: Path) -> None:
    """An agent process on a crowded host runs at nice 10 (children.agent_nice); a node
    asked for none keeps the server's 0; a bad value is refused before anything forks."""
    (tmp_path / "nice_probe.py").write_text(PROBE)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(tmp_path), env.get("PYTHONPATH", "")])
    server = ForkServer(env)
    try:
        server.wait_prepared()
        logs = {nice: tmp_path / f"{nice}.log" for nice in (10, 0)}
        for nice, log in logs.items():
            assert server.spawn("nice_probe", [], log, nice=nice).wait(timeout=20) == 0
        assert logs[10].read_text().split() == ["10", "10"]
        assert logs[0].read_text().split() == ["0", "0"]
        with pytest.raises(ValueError, match="got 20"):
            server.spawn("nice_probe", [], tmp_path / "x.log", nice=20)
        assert not (tmp_path / "x.log").exists()
    finally:
        server.close()
