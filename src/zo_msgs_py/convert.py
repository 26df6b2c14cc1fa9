"""Converters between the lockstep messages, as CDR bytes, and numpy arrays.

The nodes publish and subscribe the lockstep topics raw (``create_subscription(...,
raw=True)``, ``publish(bytes)``) and encode and decode them here with rosbags' typestore,
for speed: a PointStamped decodes in about 2.6 µs this way against 10 µs through rclpy's
message objects, a 4-pose PoseArray in 9.6 µs against 31 µs (``python -m bench``,
docs/benchmarks.md). The bytes are the standard CDR of the common_interfaces types, so
``ros2 topic echo`` and every other node read them as usual; the tests check each encoder
against rclpy's own ``deserialize_message`` and each decoder against ``serialize_message``.
No rclpy.init is needed.

Simulated time: iteration k is stamped k · dt; :func:`stamp_of` and :func:`iteration_of`
convert exactly through integer nanoseconds, so dt = 0.1 gives k · 100 000 000 ns.
Decoders return the iteration and raise :class:`ConversionError` for a stamp that is not
one, or for bytes that are not the message they should be.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
from builtin_interfaces.msg import Time
from rosbags.typesys import Stores, get_typestore

from zo_msgs_py import topics
from zo_msgs_py.units import displacement, velocity_command

FloatArray = npt.NDArray[np.float64]

#: The message definitions of ROS 2 Jazzy, for every raw (de)serialisation of the project.
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
_T = TYPESTORE.types
_Time, _Header = _T["builtin_interfaces/msg/Time"], _T["std_msgs/msg/Header"]
_Point, _Vector3 = _T["geometry_msgs/msg/Point"], _T["geometry_msgs/msg/Vector3"]
_Pose, _Quaternion = _T["geometry_msgs/msg/Pose"], _T["geometry_msgs/msg/Quaternion"]
_IDENTITY = _Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
_ZERO = _Vector3(x=0.0, y=0.0, z=0.0)


class ConversionError(ValueError):
    """A message cannot be converted (wrong dimension, bad stamp, malformed bytes)."""


#: Largest coordinate a pose or range reading may carry: far beyond any run (scenarios
#: start within 1e6), small enough that squares and sums stay finite. Beyond it a message
#: is refused as implausible, like a non-finite one.
MAX_COORDINATE = 1e9
#: Largest |reading| a measurement may carry (f at MAX_COORDINATE on any sane field).
MAX_READING = 1e30


def check_position(x: FloatArray, what: str) -> None:
    """Refuse a position (or relative positions) that is not finite or beyond
    :data:`MAX_COORDINATE`.

    Raises:
        ConversionError: Naming ``what`` and the offending value.
    """
    # Plain floats: the positions are a few coordinates, and one numpy reduction costs
    # more than the whole loop (0.6 µs against 5.5 µs for a 2-D pose).
    coordinates = x.ravel().tolist()
    for c in coordinates:
        if not -MAX_COORDINATE <= c <= MAX_COORDINATE:  # NaN and ±inf fail it too
            break
    else:
        return
    if not all(map(math.isfinite, coordinates)):
        raise ConversionError(f"{what} is not finite")
    raise ConversionError(f"{what} has a coordinate of {max(map(abs, coordinates)):.3g}, "
                          f"beyond {MAX_COORDINATE:g}")


def check_reading(y: float, what: str) -> None:
    """Refuse a reading that is not finite or beyond :data:`MAX_READING`.

    Raises:
        ConversionError: Naming ``what`` and the value.
    """
    if not (math.isfinite(y) and abs(y) <= MAX_READING):
        raise ConversionError(f"{what} = {y:.6g} is not a finite reading of magnitude at most "
                              f"{MAX_READING:g}")


class _Stamp(Protocol):
    sec: int
    nanosec: int


def dt_nanoseconds(dt: float) -> int:
    """dt in integer nanoseconds (> 0)."""
    ns = round(dt * 1e9)
    if ns <= 0:
        raise ConversionError(f"dt must be at least 1 ns, got {dt!r}")
    return ns


def _stamp_parts(k: int, dt_ns: int) -> tuple[int, int]:
    if k < 0:
        raise ConversionError(f"iteration must be ≥ 0, got {k}")
    return divmod(k * dt_ns, 1_000_000_000)


def stamp_of(k: int, dt_ns: int) -> Time:
    """The stamp of iteration k, k · dt, as an rclpy message."""
    sec, nanosec = _stamp_parts(k, dt_ns)
    return Time(sec=sec, nanosec=nanosec)


def iteration_of(stamp: _Stamp, dt_ns: int) -> int:
    """The iteration a stamp (rclpy's or rosbags' Time) belongs to.

    Raises:
        ConversionError: If the stamp is not a whole number of dt.
    """
    total = stamp.sec * 1_000_000_000 + stamp.nanosec
    k, rem = divmod(total, dt_ns)
    if rem != 0 or k < 0:
        raise ConversionError(f"stamp {stamp.sec}.{stamp.nanosec:09d} is not an iteration "
                              f"of dt = {dt_ns} ns")
    return int(k)


def _header(k: int, dt_ns: int, frame: str) -> Any:
    sec, nanosec = _stamp_parts(k, dt_ns)
    return _Header(stamp=_Time(sec=sec, nanosec=nanosec), frame_id=frame)


def _encode(msg: object, type_name: str) -> bytes:
    return bytes(TYPESTORE.serialize_cdr(msg, type_name))


def decode_message(raw: bytes, type_name: str) -> Any:
    """A message of ``type_name`` (rosbags' class) from CDR bytes.

    Raises:
        ConversionError: If the bytes are not such a message.
    """
    return _decode(raw, type_name)


def _decode(raw: bytes, type_name: str) -> Any:
    try:
        return TYPESTORE.deserialize_cdr(raw, type_name)
    except Exception as exc:  # rosbags raises several kinds for truncated or bad bytes
        raise ConversionError(f"{len(raw)} bytes are not a {type_name}: {exc}") from exc


def _xyz(v: FloatArray) -> tuple[float, float, float]:
    d = v.shape[0]
    if d not in (2, 3):
        raise ConversionError(f"only d = 2 or 3 fit a geometry message, got d = {d}")
    return float(v[0]), float(v[1]), float(v[2]) if d == 3 else 0.0


def _point(v: FloatArray) -> Any:
    a, b, c = _xyz(v)
    return _Point(x=a, y=b, z=c)


# -- /agent_i/pose, /field/minimiser: geometry_msgs/msg/PointStamped ---------------------

def encode_point(x: npt.ArrayLike, k: int, dt_ns: int, frame: str = topics.WORLD_FRAME) -> bytes:
    """A position of iteration k as PointStamped (z = 0 in 2-D)."""
    point = _point(np.asarray(x, dtype=np.float64).reshape(-1))
    return _encode(_T[topics.POSE_TYPE](header=_header(k, dt_ns, frame), point=point),
                   topics.POSE_TYPE)


def decode_point(raw: bytes, dimension: int, dt_ns: int) -> tuple[int, FloatArray]:
    """(iteration, first ``dimension`` coordinates) of a PointStamped."""
    msg = _decode(raw, topics.POSE_TYPE)
    p = msg.point
    if dimension == 2 and p.z != 0.0:
        raise ConversionError(f"a 2-D position has z = {p.z:.6g}, not 0")
    return iteration_of(msg.header.stamp, dt_ns), np.array((p.x, p.y, p.z)[:dimension])


# -- /agent_i/measurement, /field/min_value: sensor_msgs/msg/Temperature -----------------

def encode_scalar(value: float, k: int, dt_ns: int, frame: str = topics.WORLD_FRAME) -> bytes:
    """A stamped scalar (measurement or f*_k) as Temperature, variance 0."""
    msg = _T[topics.MEASUREMENT_TYPE](header=_header(k, dt_ns, frame),
                                      temperature=float(value), variance=0.0)
    return _encode(msg, topics.MEASUREMENT_TYPE)


def decode_scalar(raw: bytes, dt_ns: int) -> tuple[int, float]:
    """(iteration, value) of a Temperature."""
    msg = _decode(raw, topics.MEASUREMENT_TYPE)
    return iteration_of(msg.header.stamp, dt_ns), float(msg.temperature)


def encode_no_reading(k: int, dt_ns: int) -> bytes:
    """The measurement of a sensor that has no reading at iteration k (lost, or invalid):
    ``temperature`` NaN and ``variance`` +inf, "a value of infinite uncertainty". The
    field sends it instead of nothing, so that the lockstep need not wait out a timeout
    for every lost reading; the agents take it as a missing value."""
    msg = _T[topics.MEASUREMENT_TYPE](header=_header(k, dt_ns, topics.WORLD_FRAME),
                                      temperature=math.nan, variance=math.inf)
    return _encode(msg, topics.MEASUREMENT_TYPE)


def decode_measurement(raw: bytes, dt_ns: int, what: str = "measurement") -> tuple[int, float]:
    """(iteration, reading) of an agent's measurement: a finite reading within
    :data:`MAX_READING`, or NaN for the "no reading" message of :func:`encode_no_reading`.

    Raises:
        ConversionError: For bytes that are not the message, an off-grid stamp, or any
            other non-finite or implausible value (refused, not heard).
    """
    msg = _decode(raw, topics.MEASUREMENT_TYPE)
    k = iteration_of(msg.header.stamp, dt_ns)
    y = float(msg.temperature)
    if math.isnan(y) and math.isinf(msg.variance) and msg.variance > 0:
        return k, math.nan
    check_reading(y, f"{what} at iteration {k}")
    return k, y


# -- /agent_i/proximity: geometry_msgs/msg/PoseArray --------------------------------------

def encode_proximity(rel: npt.ArrayLike, k: int, dt_ns: int, agent: int) -> bytes:
    """Range reading: relative positions (s, d) as a PoseArray in frame ``agent_i``,
    orientations the identity."""
    arr = np.asarray(rel, dtype=np.float64)
    rows = arr.reshape(-1, arr.shape[-1]) if arr.size else ()
    poses = [_Pose(position=_point(row), orientation=_IDENTITY) for row in rows]
    msg = _T[topics.PROXIMITY_TYPE](header=_header(k, dt_ns, topics.agent_frame(agent)),
                                    poses=poses)
    return _encode(msg, topics.PROXIMITY_TYPE)


def decode_proximity(raw: bytes, dimension: int, dt_ns: int) -> tuple[int, FloatArray]:
    """(iteration, relative positions (s, d)) of a range reading."""
    msg = _decode(raw, topics.PROXIMITY_TYPE)
    xyz = np.array([(p.position.x, p.position.y, p.position.z) for p in msg.poses],
                   dtype=np.float64).reshape(-1, 3)
    if dimension == 2 and np.any(xyz[:, 2] != 0.0):
        raise ConversionError("a 2-D range reading has poses with z ≠ 0")
    return iteration_of(msg.header.stamp, dt_ns), xyz[:, :dimension].copy()


def proximity_bytes(poses: int, agent: int) -> int:
    """Size of the CDR of a range reading of ``poses`` poses from agent ``agent`` (stamps
    are fixed-size): a reading longer than that of all other agents is refused unread."""
    return len(encode_proximity(np.zeros((poses, 3)), 0, 1, agent))


# -- /agent_i/cmd_vel: geometry_msgs/msg/TwistStamped -------------------------------------

def encode_command(u: npt.ArrayLike, k: int, dt: float, dt_ns: int) -> bytes:
    """The command u_k as TwistStamped with linear = u / dt, in frame ``world``."""
    a, b, c = _xyz(velocity_command(np.asarray(u, dtype=np.float64).reshape(-1), dt))
    twist = _T["geometry_msgs/msg/Twist"](linear=_Vector3(x=a, y=b, z=c), angular=_ZERO)
    msg = _T[topics.COMMAND_TYPE](header=_header(k, dt_ns, topics.WORLD_FRAME), twist=twist)
    return _encode(msg, topics.COMMAND_TYPE)


def decode_command(raw: bytes, dimension: int, dt: float, dt_ns: int) -> tuple[int, FloatArray]:
    """(iteration, displacement u_k = linear · dt) of a command."""
    msg = _decode(raw, topics.COMMAND_TYPE)
    v = msg.twist.linear
    return (iteration_of(msg.header.stamp, dt_ns),
            displacement(np.array((v.x, v.y, v.z)[:dimension]), dt))


# -- /clock: rosgraph_msgs/msg/Clock -------------------------------------------------------

def encode_clock(k: int, dt_ns: int) -> bytes:
    sec, nanosec = _stamp_parts(k, dt_ns)
    return _encode(_T[topics.CLOCK_TYPE](clock=_Time(sec=sec, nanosec=nanosec)),
                   topics.CLOCK_TYPE)


# -- /agent_i/telemetry: sensor_msgs/msg/JointState ----------------------------------------

def encode_telemetry(values: dict[str, float], grad_est: npt.ArrayLike,
                     grad_phi: npt.ArrayLike, k: int, dt_ns: int, agent: int,
                     extra: dict[str, float] | None = None) -> bytes:
    """Telemetry of one step as a JointState (names: :func:`topics.telemetry_names`, then
    those of ``extra``, in ``position``; ``velocity`` and ``effort`` empty)."""
    ge = np.asarray(grad_est, dtype=np.float64).reshape(-1)
    gp = np.asarray(grad_phi, dtype=np.float64).reshape(-1)
    extra = extra or {}
    position = np.array([float(values[n]) for n in topics.TELEMETRY_SCALARS] + [*ge, *gp]
                        + [float(v) for v in extra.values()])
    empty = np.zeros(0)
    msg = _T[topics.TELEMETRY_TYPE](header=_header(k, dt_ns, topics.agent_frame(agent)),
                                    name=topics.telemetry_names(ge.shape[0]) + list(extra),
                                    position=position, velocity=empty, effort=empty)
    return _encode(msg, topics.TELEMETRY_TYPE)


def telemetry_values(msg: Any) -> dict[str, float]:
    """Telemetry as name → value, from a decoded JointState (rclpy's or rosbags')."""
    return dict(zip(msg.name, (float(v) for v in msg.position), strict=True))
