"""Converters and interface constants (no rclpy.init): every encoder is read back by rclpy's
own deserialiser, every decoder reads what rclpy's serialiser writes."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, PointStamped, PoseArray, TwistStamped
from hypothesis import given
from hypothesis import strategies as st
from rclpy.qos import ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, Temperature
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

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


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
NS = convert.dt_nanoseconds(0.1)


@given(d=st.sampled_from([2, 3]), k=st.integers(0, 10**6), data=st.data())
def test_point_and_scalar_cdr_match_rclpy(d: int, k: int, data: st.DataObject) -> None:
    x = np.array(data.draw(st.lists(finite, min_size=d, max_size=d)))
    raw = convert.encode_point(x, k, NS)
    msg = deserialize_message(raw, PointStamped)  # rclpy reads our bytes
    assert msg.header.frame_id == "world" and convert.iteration_of(msg.header.stamp, NS) == k
    assert [msg.point.x, msg.point.y, msg.point.z] == [*x, *([0.0] if d == 2 else [])]
    got_k, got_x = convert.decode_point(serialize_message(msg), d, NS)  # we read rclpy's
    assert got_k == k and np.array_equal(got_x, x)

    y = data.draw(finite)
    tmsg = deserialize_message(convert.encode_scalar(y, k, NS), Temperature)
    assert tmsg.temperature == y and tmsg.variance == 0.0
    assert convert.decode_scalar(serialize_message(tmsg), NS) == (k, y)


@given(d=st.sampled_from([2, 3]), s=st.integers(0, 8), seed=st.integers(0, 2**32 - 1))
def test_proximity_and_command_cdr_match_rclpy(d: int, s: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    rel = rng.normal(size=(s, d))
    msg = deserialize_message(convert.encode_proximity(rel, 3, NS, agent=2), PoseArray)
    assert msg.header.frame_id == "agent_2" and len(msg.poses) == s
    assert all(p.orientation.w == 1.0 for p in msg.poses)
    k, got = convert.decode_proximity(serialize_message(msg), d, NS)
    assert k == 3 and got.shape == (s, d) and np.array_equal(got, rel)

    u = rng.normal(size=d)
    cmd = deserialize_message(convert.encode_command(u, 5, 0.1, NS), TwistStamped)
    assert cmd.twist.linear.x == u[0] / 0.1 and cmd.twist.angular.z == 0.0
    k, step = convert.decode_command(serialize_message(cmd), d, 0.1, NS)
    np.testing.assert_allclose(step, u, rtol=1e-15)
    assert k == 5


def test_clock_cdr_matches_rclpy() -> None:
    msg = deserialize_message(convert.encode_clock(25, NS), Clock)
    assert (msg.clock.sec, msg.clock.nanosec) == (2, 500_000_000)


def test_decoders_refuse_bad_bytes_and_stamps() -> None:
    with pytest.raises(convert.ConversionError, match="3 bytes are not a geometry_msgs/msg/Poin"):
        convert.decode_point(b"abc", 2, NS)
    truncated = convert.encode_proximity(np.ones((3, 2)), 1, NS, 0)[:-9]
    with pytest.raises(convert.ConversionError, match="not a geometry_msgs/msg/PoseArray"):
        convert.decode_proximity(truncated, 2, NS)
    between = serialize_message(Temperature(header=Header(stamp=Time(sec=0,
                                                                     nanosec=150_000_000))))
    with pytest.raises(convert.ConversionError, match=r"0\.150000000 is not an iteration"):
        convert.decode_scalar(between, NS)


@given(x=st.lists(st.floats(width=64), min_size=0, max_size=12))
def test_check_position_refuses_exactly_what_is_not_finite_or_too_far(x: list[float]) -> None:
    arr = np.array(x, dtype=np.float64).reshape(-1, 2) if len(x) % 2 == 0 else np.array(x)
    finite_ = bool(np.all(np.isfinite(arr)))
    near = finite_ and (arr.size == 0 or float(np.max(np.abs(arr))) <= convert.MAX_COORDINATE)
    if near:
        convert.check_position(arr, "pose")
        return
    reason = "is not finite" if not finite_ else "has a coordinate of"
    with pytest.raises(convert.ConversionError, match=f"^pose {reason}"):
        convert.check_position(arr, "pose")


def test_check_position_names_the_coordinate() -> None:
    convert.check_position(np.array([convert.MAX_COORDINATE, -convert.MAX_COORDINATE]), "p")
    with pytest.raises(convert.ConversionError,
                       match=r"range reading has a coordinate of 2e\+09, beyond 1e\+09"):
        convert.check_position(np.array([[1.0, -2e9], [3.0, 4.0]]), "range reading")


@given(x=st.floats(width=64), y=st.floats(width=64), z=st.one_of(st.just(0.0), st.floats(width=64)),
       k=st.integers(0, 10**6), dimension=st.sampled_from([2, 3]), cut=st.booleans())
def test_decode_position_is_decode_point_then_check_position(
        x: float, y: float, z: float, k: int, dimension: int, cut: bool) -> None:
    """The nodes' fused decoder takes and refuses what the two calls take and refuse, with
    the same value and text (the bytes are written by hand: the encoder refuses nothing)."""
    raw = convert._head(k, NS, topics.WORLD_FRAME, 8) + struct.pack("<3d", x, y, z)
    if cut:
        raw = raw[:-5]

    def two_calls() -> tuple[int, np.ndarray]:
        got = convert.decode_point(raw, dimension, NS)
        convert.check_position(got[1], "pose of agent 2", got[0])
        return got

    try:
        expected = two_calls()
    except convert.ConversionError as exc:
        with pytest.raises(convert.ConversionError) as fused:
            convert.decode_position(raw, dimension, NS, "pose of agent 2")
        assert str(fused.value) == str(exc)
        return
    got = convert.decode_position(raw, dimension, NS, "pose of agent 2")
    assert got[0] == expected[0]
    np.testing.assert_array_equal(got[1], expected[1])


def test_telemetry_is_named_and_plottable() -> None:
    values = {name: float(i) for i, name in enumerate(topics.TELEMETRY_SCALARS)}
    msg = deserialize_message(convert.encode_telemetry(values, [1.0, 2.0], [3.0, 4.0], 2,
                                                       10**8, agent=1), JointState)
    got = convert.telemetry_values(msg)
    assert got["lambda"] == 0.0 and got["n_used"] == 7.0
    assert got["grad_est_y"] == 2.0 and got["grad_phi_x"] == 3.0
    assert list(msg.name) == topics.telemetry_names(2)
    assert msg.header.frame_id == "agent_1" and len(msg.velocity) == len(msg.effort) == 0


def test_geometry_messages_need_two_or_three_dimensions() -> None:
    with pytest.raises(convert.ConversionError, match="d = 4"):
        convert.encode_point(np.zeros(4), 0, 10**8)


def test_topic_names_and_types() -> None:
    assert topics.pose(3) == "/agent_3/pose"
    assert topics.command(3) == "/agent_3/cmd_vel"
    assert topics.agent_node_fqn(3) == "/agent_3/agent"
    every = topics.all_topics(2)
    assert len(every) == 7 + 5 * 2
    assert every["/rosout"] == "rcl_interfaces/msg/Log"
    assert every["/agent_1/proximity"] == "geometry_msgs/msg/PoseArray"
    with pytest.raises(ValueError, match="agent id must be ≥ 0, got -1"):
        topics.namespace(-1)


def test_qos_profiles() -> None:
    assert qos.LOCKSTEP.profile.reliability == ReliabilityPolicy.RELIABLE
    assert qos.LOCKSTEP.describe() == "reliable, volatile, keep_last(64)"
    assert qos.CLOCK.profile.depth == 1


def _reference_markers(k: int, x: np.ndarray, edges: list[tuple[int, int]],
                       x_star: np.ndarray | None) -> MarkerArray:
    """The hub's markers built from rclpy's message classes, field by field, as the hub
    built them before :class:`convert.MarkerEncoder`."""
    def point(p: np.ndarray) -> Point:
        return Point(x=float(p[0]), y=float(p[1]), z=float(p[2]) if len(p) == 3 else 0.0)

    def marker(mid: int, ns: str, kind: int, scale: float, rgba: tuple[float, ...]) -> Marker:
        m = Marker()
        m.header.stamp = convert.stamp_of(k, NS)
        m.header.frame_id = topics.WORLD_FRAME
        m.ns, m.id, m.type, m.action = ns, mid, kind, Marker.ADD
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = scale
        m.color = ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
        return m

    pts = [point(p) for p in x]
    agents = marker(0, "agents", Marker.SPHERE_LIST, 0.6, (0.1, 0.4, 0.9, 1.0))
    agents.points = pts
    lines = marker(1, "edges", Marker.LINE_LIST, 0.08, (0.3, 0.3, 0.3, 1.0))
    lines.points = [pts[a] for e in edges for a in e]
    out = MarkerArray(markers=[agents, lines])
    if x_star is not None:
        star = marker(2, "minimiser", Marker.SPHERE, 0.8, (1.0, 0.8, 0.0, 1.0))
        star.pose.position = point(x_star)
        out.markers.append(star)
    return out


@pytest.mark.parametrize("d", [2, 3])
@given(k=st.integers(0, 10**7), seed=st.integers(0, 2**32 - 1), star=st.booleans())
def test_markers_cdr_matches_rclpy(d: int, k: int, seed: int, star: bool) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(0, 9))
    pairs = rng.integers(0, max(n, 1), size=(int(rng.integers(0, 12)) if n else 0, 2))
    edges = [(int(a), int(b)) for a, b in pairs]
    x = rng.normal(size=(n, d)) * 100
    x_star = rng.normal(size=d) if star else None
    got = convert.MarkerEncoder(n, edges, d, NS).encode(k, x, x_star)
    # Compared as rclpy reads them (rclpy leaves its padding bytes unset, and keeps the
    # colours as doubles until they are serialised as float32).
    want = deserialize_message(serialize_message(_reference_markers(k, x, edges, x_star)),
                               MarkerArray)
    assert deserialize_message(got, MarkerArray) == want


def test_markers_need_two_or_three_dimensions() -> None:
    with pytest.raises(convert.ConversionError, match="d = 4"):
        convert.MarkerEncoder(3, [], 4, NS)


def test_the_inputs_are_offered_transient_local() -> None:
    from rclpy.qos import DurabilityPolicy
    assert qos.LOCKSTEP_INPUTS.describe() == "reliable, transient_local, keep_last(64)"
    assert qos.LOCKSTEP_INPUTS.profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert qos.Qos.from_rosbag2(qos.LOCKSTEP_INPUTS.as_rosbag2()) == qos.LOCKSTEP_INPUTS
