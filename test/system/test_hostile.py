"""Hostile messages on the live topics of a real run: refused, counted, reported, harmless.

An intruder node in this process joins the run's domain and, every iteration it hears on
/clock, publishes NaN, huge, wrongly stamped and wrongly sized messages on the topics the
nodes read, for the current iteration and the next (so some arrive before the real ones).
The recorded run must still equal the simulator's, no agent may be held or time out, and
the report must show the refusals.
"""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import PointStamped, PoseArray, TwistStamped
from rclpy.executors import SingleThreadedExecutor
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, Temperature

from zo_field import sim
from zo_field.bag.reader import load_run
from zo_field.world import scenario
from zo_msgs_py import convert, qos, topics

from .conftest import LaunchedRun, wait_for

DEFAULT = scenario.load(scenario.builtin("default"))
DT_NS = convert.dt_nanoseconds(DEFAULT.dt)
#: Long enough that the intruder hears the run even when it discovers the hub late: 150
#: iterations (1–2 s) were over before the intruder matched /clock in 2 of 13 runs.
ITERATIONS = 600
TARGETS = (0, 3, 5)
FAR = 10**9  # an iteration far beyond the run


def _command(v: list[float], k: int) -> bytes:
    return convert.encode_command(np.array(v) * DEFAULT.dt, k, DEFAULT.dt, DT_NS)


class Intruder:
    """A node that floods the run's input topics with invalid messages."""

    def __init__(self, domain: int) -> None:
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("intruder", context=self.ctx)
        pub = self.node.create_publisher
        self.pubs = {j: {"pose": pub(PointStamped, topics.pose(j), qos.LOCKSTEP.profile),
                         "meas": pub(Temperature, topics.measurement(j), qos.LOCKSTEP.profile),
                         "prox": pub(PoseArray, topics.proximity(j), qos.LOCKSTEP.profile),
                         "cmd": pub(TwistStamped, topics.command(j), qos.LOCKSTEP.profile),
                         "tel": pub(JointState, topics.telemetry(j), qos.LOCKSTEP.profile)}
                     for j in TARGETS}
        self.sent = 0
        self.iterations_heard = 0
        self.crowd = {j: convert.encode_proximity(np.ones((10_000, 2)), FAR, DT_NS, j)
                      for j in TARGETS}
        self.node.create_subscription(Clock, topics.CLOCK, self.on_clock, qos.CLOCK.profile,
                                      raw=True)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.spin, daemon=True)
        self.thread.start()

    def spin(self) -> None:
        while not self.stop.is_set():
            self.ex.spin_once(timeout_sec=0.05)

    def on_clock(self, raw: bytes) -> None:
        msg = convert.decode_message(raw, topics.CLOCK_TYPE)
        k = (msg.clock.sec * 1_000_000_000 + msg.clock.nanosec) // DT_NS
        self.iterations_heard += 1
        off_grid = PointStamped()
        off_grid.header.stamp.sec, off_grid.header.stamp.nanosec = divmod(k * DT_NS + 1, 10**9)
        nan, inf = float("nan"), float("inf")
        for j, p in self.pubs.items():
            out: list[tuple[str, object]] = []
            for kk in (k, k + 1):
                out += [("pose", convert.encode_point([nan, 0.0], kk, DT_NS)),
                        ("pose", convert.encode_point([1e300, 0.0], kk, DT_NS)),
                        ("meas", convert.encode_scalar(nan, kk, DT_NS)),
                        ("meas", convert.encode_scalar(1e200, kk, DT_NS)),
                        ("prox", convert.encode_proximity([[nan, 1.0]], kk, DT_NS, j)),
                        ("prox", convert.encode_proximity(np.ones((DEFAULT.n, 2)), kk, DT_NS,
                                                          j)),
                        ("cmd", _command([nan, 0.0], kk)), ("cmd", _command([1e6, 0.0], kk)),
                        ("cmd", _command([inf, inf], kk))]
            out += [("pose", convert.encode_point([1.0, 2.0], FAR, DT_NS)),
                    ("meas", convert.encode_scalar(1.0, FAR, DT_NS)),
                    ("cmd", _command([0.1, 0.0], FAR)),
                    ("pose", off_grid),
                    ("tel", convert.encode_telemetry({n: 0.0 for n in topics.TELEMETRY_SCALARS},
                                                     [0.0], [0.0], k, DT_NS, j)),
                    ("pose", b"\x00\x01\x00\x00garbage")]
            if k % 10 == 0:
                out.append(("prox", self.crowd[j]))
            for kind, data in out:
                p[kind].publish(data)
                self.sent += 1

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=10)
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def test_hostile_messages_are_refused_counted_and_change_nothing(tmp_path: Path,
                                                                 domain: int) -> None:
    # The intruder joins the domain first, so that it hears the run as early as discovery
    # allows (up to about 3 s here, while the run is ITERATIONS long).
    intruder = Intruder(domain)
    try:
        run = LaunchedRun(tmp_path / "runs", "hostile", domain,
                          ["--iterations", str(ITERATIONS)])
        try:
            wait_for(lambda: intruder.sent > 0, 90, "the intruder to hear the run")
            assert run.wait(timeout=300) == 0, run.output
        finally:
            run.kill()
    finally:
        intruder.close()
    # /clock has depth 1: a busy intruder skips iterations (on a loaded machine most of
    # them), but it must have acted on many.
    assert intruder.iterations_heard >= 10, intruder.iterations_heard
    _, rec = load_run(run.folder / "bag")
    ref = sim.simulate(DEFAULT, iterations=ITERATIONS)
    np.testing.assert_allclose(rec.x, ref.x, rtol=0, atol=1e-9)  # the same run
    np.testing.assert_allclose(rec.u, ref.u, rtol=0, atol=1e-9)
    assert np.all(rec.telemetry["timeouts"] == 0)  # nobody waited for a neighbour
    summary = json.loads((run.folder / "summary.json").read_text())
    refused = summary["refused"]
    assert all(refused["agents"][str(j)] > 0 for j in TARGETS), refused
    assert refused["field"] > 0 and refused["hub"] > 0, refused
    assert sum(refused["bag"].values()) > 0, refused
    assert not any("no command from agents" in e for e in summary["events"])  # none held
    report = (run.folder / "report.md").read_text()
    assert "inputs refused by the agents" in report and "commands refused by the hub" in report
    assert Path(run.folder / "bag" / "metadata.yaml").exists()
