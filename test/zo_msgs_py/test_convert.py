"""Converters and interface constants, tested by building messages directly (no rclpy.init)."""

from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from hypothesis import given
from hypothesis import strategies as st
from rclpy.qos import ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from zo_msgs_py import convert, qos, topics


@given(k=st.integers(0, 10**7), dt=st.sampled_from([0.1, 0.05, 0.01, 1.0, 0.2, 1 / 3]))
def test_stamps_round_trip_exactly(k: int, dt: float) -> None:
    ns = convert.dt_nanoseconds(dt)
    stamp = convert.stamp_of(k, ns)
    assert 0 <= stamp.nanosec < 10**9
    assert convert.iteration_of(stamp, ns) == k


def test_stamp_between_iterations_is_refused() -> None:
    with pytest.raises(convert.ConversionError, match=r"stamp 0.150000000 is not an iteration"):
        convert.iteration_of(Time(sec=0, nanosec=150_000_000), 100_000_000)
    with pytest.raises(convert.ConversionError, match="at least 1 ns"):
        convert.dt_nanoseconds(0.0)


@pytest.mark.parametrize("d", [2, 3])
def test_messages_round_trip_through_cdr(d: int) -> None:
    rng = np.random.default_rng(d)
    ns = convert.dt_nanoseconds(0.1)
    x = rng.normal(size=d)
    msg = deserialize_message(serialize_message(convert.point_msg(x, 7, ns)),
                              type(convert.point_msg(x, 7, ns)))
    assert np.array_equal(convert.point_array(msg, d), x)
    assert convert.iteration_of(msg.header.stamp, ns) == 7
    rel = rng.normal(size=(4, d))
    prox = convert.proximity_msg(rel, 3, ns, agent=2)
    assert prox.header.frame_id == "agent_2"
    assert np.array_equal(convert.proximity_array(prox, d), rel)
    assert convert.proximity_array(convert.proximity_msg(np.zeros((0, d)), 3, ns, 2), d).shape \
        == (0, d)
    u = rng.normal(size=d)
    cmd = convert.command_msg(u, 5, 0.1, ns)
    np.testing.assert_allclose(cmd.twist.linear.x, u[0] / 0.1)
    np.testing.assert_allclose(convert.command_step(cmd, 0.1, d), u, rtol=1e-15)
    y = convert.scalar_msg(-3.25, 9, ns)
    assert convert.scalar_value(y) == -3.25 and y.variance == 0.0


def test_telemetry_is_named_and_plottable() -> None:
    values = {name: float(i) for i, name in enumerate(topics.TELEMETRY_SCALARS)}
    msg = convert.telemetry_msg(values, [1.0, 2.0], [3.0, 4.0], 2, 10**8, agent=1)
    assert isinstance(msg, JointState)
    got = convert.telemetry_values(msg)
    assert got["lambda"] == 0.0 and got["n_used"] == 7.0
    assert got["grad_est_y"] == 2.0 and got["grad_phi_x"] == 3.0
    assert list(msg.name) == topics.telemetry_names(2)


def test_geometry_messages_need_two_or_three_dimensions() -> None:
    with pytest.raises(convert.ConversionError, match="d = 4"):
        convert.point_msg(np.zeros(4), 0, 10**8)


def test_topic_names_and_types() -> None:
    assert topics.pose(3) == "/agent_3/pose"
    assert topics.command(3) == "/agent_3/cmd_vel"
    assert topics.agent_node_fqn(3) == "/agent_3/agent"
    every = topics.all_topics(2)
    assert len(every) == 5 + 5 * 2
    assert every["/agent_1/proximity"] == "geometry_msgs/msg/PoseArray"
    with pytest.raises(ValueError, match="agent id must be ≥ 0, got -1"):
        topics.namespace(-1)


def test_qos_profiles() -> None:
    assert qos.LOCKSTEP.reliability == ReliabilityPolicy.RELIABLE
    assert qos.describe(qos.LOCKSTEP) == "reliable, volatile, keep_last(16)"
    assert qos.CLOCK.depth == 1
