"""The agent node with injected messages (real rclpy, real DDS, an isolated domain).

Late, duplicated, reordered and stale messages; non-finite readings; a silent neighbour;
a second publisher on an input topic.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseArray, TwistStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy
from sensor_msgs.msg import JointState, Temperature

from zo_agent.core.step import agent_step
from zo_agent.ros.node import AgentNode
from zo_field.world import scenario
from zo_msgs_py import convert, qos, topics
from zo_msgs_py.units import velocity_command

SC = scenario.load(scenario.builtin("default"))
AGENT = 1  # a ring agent: neighbours 0, 2, 6
NB = list(SC.formation.neighbours[AGENT])
DT_NS = convert.dt_nanoseconds(SC.dt)
_domain = [230 - os.getpid() % 20]


class World:
    """Stands in for the hub and the field, and listens to the agent."""

    def __init__(self, timeout: float = 0.4, sent_before: int | None = None) -> None:
        """``sent_before``: the inputs of that iteration are published, transient local as
        the hub and the field offer them, before the agent exists; it then has
        ``--catch-up`` (a replacement for an unfed agent)."""
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        _domain[0] -= 1
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=_domain[0])
        self.node = Node("world", context=self.ctx)
        ids = [AGENT, *NB]
        inputs = (qos.LOCKSTEP if sent_before is None else qos.LOCKSTEP_INPUTS).profile
        self.pose = {j: self.node.create_publisher(PointStamped, topics.pose(j), inputs)
                     for j in ids}
        self.meas = {j: self.node.create_publisher(Temperature, topics.measurement(j), inputs)
                     for j in ids}
        self.prox = self.node.create_publisher(PoseArray, topics.proximity(AGENT), inputs)
        if sent_before is not None:
            self.send(sent_before, *self.inputs(sent_before))
        params = {"agent_id": AGENT, "neighbours": NB, "dimension": 2, "dt": SC.dt,
                  "desired_displacements": [float(v) for v in
                                            SC.formation.displacements(AGENT).reshape(-1)],
                  "neighbour_timeout": timeout, "iterations": 100, "agents": SC.n,
                  **SC.agent.values()}
        self.agent = AgentNode(AGENT, catch_up=sent_before is not None, context=self.ctx,
                               parameter_overrides=[Parameter(k, value=v)
                                                    for k, v in params.items()])
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.agent)
        self.ex.add_node(self.node)
        self.cmds: list[TwistStamped] = []
        self.tel: list[JointState] = []
        self.diag: list[str] = []
        self.node.create_subscription(TwistStamped, topics.command(AGENT), self.cmds.append,
                                      qos.LOCKSTEP.profile)
        self.node.create_subscription(JointState, topics.telemetry(AGENT), self.tel.append,
                                      qos.LOCKSTEP.profile)
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, lambda m:
                                      self.diag.extend(s.message for s in m.status),
                                      qos.DIAGNOSTICS.profile)
        self.spin_until(lambda: not self.agent.ready.missing(), 15, "the agent's endpoints")
        self.spin_until(lambda: self.node.count_subscribers(topics.pose(AGENT)) >= 1 and all(
            p.get_subscription_count() >= 1 for p in [*self.pose.values(), *self.meas.values()])
                        and self.node.count_publishers(topics.command(AGENT)) >= 1, 15,
                        "the world's endpoints")

    def spin_until(self, pred, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.ex.spin_once(timeout_sec=0.02)
            if pred():
                return
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")

    def close(self) -> None:
        self.ex.shutdown()
        self.agent.destroy_node()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)

    # inputs of iteration k
    def inputs(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = SC.initial + 0.01 * k
        y = SC.field.value(x, k)
        from zo_field.world.sensing import sensed_relative
        return x, y, sensed_relative(x, AGENT, SC.agent.sensing_radius)

    def send(self, k: int, x: np.ndarray, y: np.ndarray, rel: np.ndarray,
             skip: tuple[int, ...] = ()) -> None:
        for j in [AGENT, *NB]:
            if j in skip:
                continue
            self.pose[j].publish(convert.encode_point(x[j], k, DT_NS))
            self.meas[j].publish(convert.encode_scalar(float(y[j]), k, DT_NS))
        self.prox.publish(convert.encode_proximity(rel, k, DT_NS, AGENT))

    def expected(self, x: np.ndarray, y: np.ndarray, rel: np.ndarray) -> np.ndarray:
        r = agent_step(x[AGENT], float(y[AGENT]), x[NB], y[NB],
                       SC.formation.displacements(AGENT), rel, SC.agent)
        return velocity_command(r.u, SC.dt)


@pytest.fixture
def world() -> Iterator[World]:
    w = World()
    yield w
    w.close()


def _vel(msg: TwistStamped) -> np.ndarray:
    return np.array([msg.twist.linear.x, msg.twist.linear.y])


def _k(msg: TwistStamped) -> int:
    return convert.iteration_of(msg.header.stamp, DT_NS)


def test_reordered_iterations_newest_complete_wins_older_are_stale(world: World) -> None:
    """The hub never sends k + 1 before k is over, so once k + 1 is complete, k is stale."""
    in0, in1, in2 = world.inputs(0), world.inputs(1), world.inputs(2)
    world.send(0, *in0, skip=(NB[1],))  # iteration 0 incomplete ...
    world.send(1, *in1)  # ... iteration 1 complete: acted on
    world.spin_until(lambda: len(world.cmds) >= 1, 10, "the command of iteration 1")
    world.send(0, *in0)  # the rest of iteration 0 arrives late: ignored
    world.send(2, *in2)
    world.spin_until(lambda: len(world.cmds) >= 2, 10, "the command of iteration 2")
    assert [_k(c) for c in world.cmds] == [1, 2]
    np.testing.assert_array_equal(_vel(world.cmds[0]), world.expected(*in1))
    np.testing.assert_array_equal(_vel(world.cmds[1]), world.expected(*in2))


def test_duplicates_first_wins_and_stale_messages_are_ignored(world: World) -> None:
    x, y, rel = world.inputs(0)
    world.send(0, x, y, rel, skip=(NB[0],))
    bad_x = x.copy()
    bad_x[AGENT] += 5.0  # a conflicting duplicate of the agent's own pose
    world.pose[AGENT].publish(convert.encode_point(bad_x[AGENT], 0, DT_NS))
    world.spin_until(lambda: world.agent.buffer.pending.get(0) is not None, 5, "pending iteration")
    world.pose[NB[0]].publish(convert.encode_point(x[NB[0]], 0, DT_NS))
    world.meas[NB[0]].publish(convert.encode_scalar(float(y[NB[0]]), 0, DT_NS))
    world.spin_until(lambda: len(world.cmds) >= 1, 10, "the command")
    np.testing.assert_array_equal(_vel(world.cmds[0]), world.expected(x, y, rel))
    world.send(0, *world.inputs(0))  # the whole iteration again, after it is done
    end = time.monotonic() + 0.5
    while time.monotonic() < end:
        world.ex.spin_once(timeout_sec=0.02)
    assert len(world.cmds) == 1


def test_non_finite_reading_is_refused_counted_and_not_heard(world: World) -> None:
    x, y, rel = world.inputs(0)
    y_bad = y.copy()
    y_bad[NB[1]] = float("nan")
    world.send(0, x, y_bad, rel)
    t0 = time.monotonic()
    world.spin_until(lambda: len(world.cmds) >= 1 and len(world.tel) >= 1, 10, "the command")
    assert time.monotonic() - t0 >= 0.35  # not heard: acted after neighbour_timeout
    np.testing.assert_array_equal(_vel(world.cmds[0]), world.expected(x, y_bad, rel))
    assert np.all(np.isfinite(_vel(world.cmds[0])))
    tel = convert.telemetry_values(world.tel[0])
    assert tel["refused"] == 1.0 and tel["timeouts"] == 1.0


def _raw_proximity(n: int, k: int) -> bytes:
    return convert.encode_proximity(np.ones((n, 2)), k, DT_NS, AGENT)


def test_forged_inputs_first_do_not_displace_the_real_ones(world: World) -> None:
    """NaN, huge, wrongly stamped and oversized messages sent before the real ones."""
    x, y, rel = world.inputs(0)
    nb = NB[1]
    forged_pose = world.pose[nb]
    forged_pose.publish(convert.encode_point([float("nan"), 0.0], 0, DT_NS))
    forged_pose.publish(convert.encode_point([1e300, 0.0], 0, DT_NS))
    forged_pose.publish(convert.encode_point([1.0, 0.0], 10**9, DT_NS))  # beyond the run
    world.meas[nb].publish(convert.encode_scalar(1e200, 0, DT_NS))
    world.meas[nb].publish(convert.encode_scalar(float("inf"), 0, DT_NS))
    world.prox.publish(_raw_proximity(10_000, 0))  # 10,000 poses on a range sensor
    world.prox.publish(_raw_proximity(3, 0)[:-7])  # truncated bytes
    p = PointStamped()
    p.header.stamp.nanosec = 1  # not an iteration
    world.pose[nb].publish(p)
    world.spin_until(lambda: world.agent.refused >= 8, 10, "eight refusals")
    world.send(0, x, y, rel)
    t0 = time.monotonic()
    world.spin_until(lambda: len(world.cmds) >= 1 and len(world.tel) >= 1, 10, "the command")
    assert time.monotonic() - t0 < 0.35  # nothing waited for a timeout
    np.testing.assert_array_equal(_vel(world.cmds[0]), world.expected(x, y, rel))
    tel = convert.telemetry_values(world.tel[0])
    assert tel["refused"] == 8.0 and tel["timeouts"] == 0.0
    assert 10**9 not in world.agent.buffer.pending  # nothing kept for the bogus iteration


def test_silent_neighbour_is_left_out_after_the_timeout(world: World) -> None:
    x, y, rel = world.inputs(0)
    world.send(0, x, y, rel, skip=(NB[2],))
    t0 = time.monotonic()
    world.spin_until(lambda: len(world.cmds) >= 1, 10, "a command without the neighbour")
    assert time.monotonic() - t0 >= 0.35  # waited for neighbour_timeout = 0.4 s
    x_missing, y_missing = x.copy(), y.copy()
    x_missing[NB[2]] = np.nan
    y_missing[NB[2]] = np.nan
    np.testing.assert_array_equal(_vel(world.cmds[0]), world.expected(x_missing, y_missing, rel))
    world.spin_until(lambda: any("acting without them" in d for d in world.diag), 5,
                     "the timeout on /diagnostics")
    assert convert.telemetry_values(world.tel[0])["timeouts"] == 1.0


def test_second_publisher_on_an_input_topic_is_flagged(world: World) -> None:
    rogue = world.node.create_publisher(Temperature, topics.measurement(NB[0]),
                                        qos.LOCKSTEP.profile)
    world.spin_until(lambda: any(f"{topics.measurement(NB[0])} has 2 publishers" in d
                                 for d in world.diag), 10, "the rogue publisher flagged")
    world.node.destroy_publisher(rogue)
    world.send(0, *world.inputs(0))
    world.spin_until(lambda: len(world.tel) >= 1, 10, "telemetry")
    assert convert.telemetry_values(world.tel[0])["rogue_topics"] >= 1.0


def test_bad_neighbour_timeout_is_refused(world: World) -> None:
    res = world.agent.set_parameters([Parameter("neighbour_timeout", value=-1.0)])[0]
    assert not res.successful and "neighbour_timeout" in res.reason and "-1.0" in res.reason


def test_the_watchdog_looks_every_eighth_of_the_timeout_at_most_every_quarter_second(
        world: World) -> None:
    from zo_agent.ros.node import WATCHDOG_PERIOD

    assert world.agent.watchdog.timer_period_ns == 50_000_000  # 0.4 s / 8
    assert world.agent.set_parameters([Parameter("neighbour_timeout", value=10.0)])[0].successful
    assert world.agent.watchdog.timer_period_ns == round(WATCHDOG_PERIOD * 1e9) == 250_000_000
    assert world.agent.set_parameters([Parameter("neighbour_timeout", value=0.8)])[0].successful
    assert world.agent.watchdog.timer_period_ns == 100_000_000


def test_parameters_are_declared_from_the_table_with_their_ranges(world: World) -> None:
    from zo_agent.core.params import PARAMETERS

    described = world.agent.describe_parameters([p.name for p in PARAMETERS])
    for p, d in zip(PARAMETERS, described, strict=True):
        assert p.doc in d.description
        assert d.read_only == (not p.runtime)
        if p.kind is float:
            (r,) = d.floating_point_range
            assert r.from_value <= float(world.agent.get_parameter(p.name).value) <= r.to_value
    # The open end of a range, which a descriptor cannot state, is refused by the node.
    res = world.agent.set_parameters([Parameter("cond_limit", value=1.0)])
    assert not res[0].successful and "cond_limit must be > 1, got 1.0" in res[0].reason
    res = world.agent.set_parameters([Parameter("c", value=-3.0)])
    assert not res[0].successful
    # What the hub depends on too is read-only, and says so.
    for name in ("sensing_radius", "r_safe", "step_fraction"):
        res = world.agent.set_parameters([Parameter(name, value=0.3)])
        assert not res[0].successful and "read-only" in res[0].reason
    res = world.agent.set_parameters([Parameter("c", value=50.0)])
    assert res[0].successful and world.agent.params.c == 50.0


def test_an_agent_process_loads_the_compiled_step_before_it_joins_dds(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Loaded inside the node, after its participant had joined, numba's 0.65 s of CPU left
    1–3 of 61 cold agent processes undiscovered (3 of 3 starts); main loads it first."""
    from zo_agent.ros import node

    calls: list[str] = []
    monkeypatch.setattr(node.scalar, "warm_up", lambda: calls.append("warm_up"))
    monkeypatch.setattr(node.runtime, "run", lambda *a, **k: calls.append("run") or 0)
    assert node.main(["zo-agent", "--ids", "0"]) == 0
    assert calls == ["warm_up", "run"]


def _input_durabilities(agent: AgentNode) -> set[DurabilityPolicy]:
    return {s.qos_profile.durability for s in agent.subscriptions
            if s.topic_name in agent.inputs}


def test_a_catch_up_agent_acts_on_inputs_sent_before_it_existed() -> None:
    """``--catch-up`` (the launcher's replacement for an agent unfed in iteration 0): the
    inputs of the iteration in progress, published before the agent existed, arrive from
    the publishers' transient-local history, and it steps on them."""
    w = World(sent_before=0)
    try:
        assert _input_durabilities(w.agent) == {DurabilityPolicy.TRANSIENT_LOCAL}
        w.spin_until(lambda: len(w.cmds) >= 1, 10, "the command of iteration 0")
        assert [_k(c) for c in w.cmds] == [0]
        np.testing.assert_array_equal(_vel(w.cmds[0]), w.expected(*w.inputs(0)))
    finally:
        w.close()


def test_an_ordinary_agent_subscribes_its_inputs_volatile(world: World) -> None:
    """It gets nothing old, and a volatile publisher (``ros2 topic pub``) reaches it."""
    assert _input_durabilities(world.agent) == {DurabilityPolicy.VOLATILE}
