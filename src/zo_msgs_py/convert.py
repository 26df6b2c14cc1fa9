"""Converters between the lockstep messages, as CDR bytes, and numpy arrays.

The nodes publish and subscribe the lockstep topics raw (``create_subscription(...,
raw=True)``, ``publish(bytes)``) and encode and decode them here. The lockstep's messages
are fixed layouts of a header and a few float64s, so their codecs write and read the CDR
with ``struct`` (see "the lockstep messages' CDR" below), about 3 to 6 times as fast as
rosbags' typestore, which stays the reference the tests compare them with and reads
whatever they do not (big-endian or damaged bytes). The bytes are the standard CDR of the
common_interfaces types, so ``ros2 topic echo`` and every other node read them as usual;
the tests check each encoder against rclpy's own ``deserialize_message`` and each decoder
against ``serialize_message``. No rclpy.init is needed.

Simulated time: iteration k is stamped k · dt; :func:`stamp_of` and :func:`iteration_of`
convert exactly through integer nanoseconds, so dt = 0.1 gives k · 100 000 000 ns.
Decoders return the iteration and raise :class:`ConversionError` for a stamp that is not
one, or for bytes that are not the message they should be.
"""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import Sequence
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


class ConversionError(ValueError):
    """A message cannot be converted (wrong dimension, bad stamp, malformed bytes)."""


#: Largest coordinate a pose or range reading may carry: far beyond any run (scenarios
#: start within 1e6), small enough that squares and sums stay finite. Beyond it a message
#: is refused as implausible, like a non-finite one.
MAX_COORDINATE = 1e9
#: Largest |reading| a measurement may carry (f at MAX_COORDINATE on any sane field).
MAX_READING = 1e30


def check_position(x: FloatArray, what: str, k: int | None = None) -> None:
    """Refuse a position (or relative positions) that is not finite or beyond
    :data:`MAX_COORDINATE`.

    Raises:
        ConversionError: Naming ``what`` (and the iteration ``k``, if given: the text is
            put together only then, since this runs for every message) and the value.
    """
    # Plain floats: the positions are a few coordinates, and one numpy reduction costs
    # more than the whole loop (0.6 µs against 5.5 µs for a 2-D pose).
    _check_coordinates(x.ravel().tolist(), what, k)


def _check_coordinates(coordinates: Sequence[float], what: str, k: int | None) -> None:
    """:func:`check_position` of the coordinates as floats."""
    for c in coordinates:
        if not -MAX_COORDINATE <= c <= MAX_COORDINATE:  # NaN and ±inf fail it too
            break
    else:
        return
    if k is not None:
        what = f"{what} at iteration {k}"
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
    return _iteration(stamp.sec, stamp.nanosec, dt_ns)


def _iteration(sec: int, nanosec: int, dt_ns: int) -> int:
    k, rem = divmod(sec * 1_000_000_000 + nanosec, dt_ns)
    if rem != 0 or k < 0:
        raise ConversionError(f"stamp {sec}.{nanosec:09d} is not an iteration "
                              f"of dt = {dt_ns} ns")
    return int(k)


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


# -- the lockstep messages' CDR, by struct -------------------------------------------------
#
# Every lockstep message is a std_msgs/Header (stamp, frame_id) and a few float64s, or
# sequences of them, so its CDR is a fixed layout once its frame_id is known. The encoders
# below write it with struct and the decoders read it so, the same bytes and values as
# rosbags' typestore (tests compare both on generated messages, valid and damaged) at a
# fraction of its cost: rosbags builds a message object per nested type and looks each
# type up anew, so a PointStamped decoded in 4.1 µs and encoded in 6.2 µs, and an
# iteration of the default scenario has about 75 decodes and 38 encodes. A decoder reads
# only little-endian bytes of the expected size with a well-formed frame_id; anything else
# (big-endian CDR, a damaged message) goes to rosbags' typestore, which decodes it or says
# why not, as before.

#: The encapsulation of little-endian plain CDR, as rosbags and rclpy write it.
_LE = b"\x00\x01\x00\x00"
_STAMP = struct.Struct("<iI")
#: A header's stamp and the length of its frame_id (with the NUL), from byte 4.
_HEAD = struct.Struct("<iII")
_U32 = struct.Struct("<I")


@functools.cache
def _f64s(count: int) -> struct.Struct:
    """The layout of ``count`` little-endian float64s (one per count, made once)."""
    return struct.Struct(f"<{count}d")


def _padding(pos: int, alignment: int) -> int:
    """Bytes from ``pos`` (counted from the start of the message's bytes) to CDR
    ``alignment``, which counts from the end of the 4-byte encapsulation."""
    return -(pos - 4) % alignment


@functools.cache
def _frame(frame: str, alignment: int) -> bytes:
    """A header's frame_id (length, UTF-8, NUL), padded for a field of ``alignment``."""
    text = frame.encode() + b"\0"
    return _U32.pack(len(text)) + text + bytes(_padding(16 + len(text), alignment))


def _head(k: int, dt_ns: int, frame: str, alignment: int) -> bytes:
    """The encapsulation and header of iteration k, padded for a field of ``alignment``."""
    return _LE + _STAMP.pack(*_stamp_parts(k, dt_ns)) + _frame(frame, alignment)


def _body(raw: bytes, alignment: int) -> tuple[int, int, int] | None:
    """(stamp seconds, nanoseconds, offset of the field after the header, aligned) of
    little-endian CDR with a well-formed header, else None (for rosbags to read)."""
    if len(raw) < 16 or raw[0] != 0 or raw[1] != 1:
        return None
    sec, nanosec, length = _HEAD.unpack_from(raw, 4)
    end = 16 + length
    if length < 1 or end > len(raw) or raw[end - 1] != 0:
        return None
    try:
        raw[16:end - 1].decode()
    except UnicodeDecodeError:
        return None
    return sec, nanosec, end + _padding(end, alignment)


def _fits(raw: bytes, size: int) -> bool:
    """Whether bytes of ``size`` (to the end of the last field) are all of ``raw``, as
    rosbags has it: up to 3 bytes of padding may follow."""
    return size <= len(raw) <= size + 3


def _floats(raw: bytes, count: int) -> tuple[int, int, tuple[float, ...]] | None:
    """(stamp seconds, nanoseconds, values) of a header and ``count`` float64s, else None."""
    body = _body(raw, 8)
    if body is None or not _fits(raw, body[2] + 8 * count):
        return None
    return body[0], body[1], _f64s(count).unpack_from(raw, body[2])


# -- /agent_i/pose, /field/minimiser: geometry_msgs/msg/PointStamped ---------------------

def encode_point(x: npt.ArrayLike, k: int, dt_ns: int, frame: str = topics.WORLD_FRAME) -> bytes:
    """A position of iteration k as PointStamped (z = 0 in 2-D)."""
    return _head(k, dt_ns, frame, 8) + _f64s(3).pack(
        *_xyz(np.asarray(x, dtype=np.float64).reshape(-1)))


def _point(raw: bytes, dimension: int) -> tuple[int, int, tuple[float, ...]]:
    """(stamp seconds, nanoseconds, (x, y, z)) of a PointStamped; z must be 0 in 2-D."""
    got = _floats(raw, 3)
    if got is None:
        msg = _decode(raw, topics.POSE_TYPE)
        p = msg.point
        got = msg.header.stamp.sec, msg.header.stamp.nanosec, (p.x, p.y, p.z)
    xyz = got[2]
    if dimension == 2 and xyz[2] != 0.0:
        raise ConversionError(f"a 2-D position has z = {xyz[2]:.6g}, not 0")
    return got


def decode_point(raw: bytes, dimension: int, dt_ns: int) -> tuple[int, FloatArray]:
    """(iteration, first ``dimension`` coordinates) of a PointStamped."""
    sec, nanosec, xyz = _point(raw, dimension)
    return _iteration(sec, nanosec, dt_ns), np.array(xyz[:dimension])


def decode_position(raw: bytes, dimension: int, dt_ns: int, what: str) -> tuple[int, FloatArray]:
    """:func:`decode_point` of a position that must be plausible, as :func:`check_position`
    has it: the nodes' decoder of every pose they hear. It checks the decoded floats
    before it makes an array: 2.1 µs per pose against 2.5 for the two calls.

    Raises:
        ConversionError: As :func:`decode_point`, and as :func:`check_position` naming
            ``what`` and the iteration.
    """
    sec, nanosec, xyz = _point(raw, dimension)
    k = _iteration(sec, nanosec, dt_ns)
    _check_coordinates(xyz, what, k)
    return k, np.array(xyz[:dimension])


# -- /agent_i/measurement, /field/min_value: sensor_msgs/msg/Temperature -----------------

def encode_scalar(value: float, k: int, dt_ns: int, frame: str = topics.WORLD_FRAME) -> bytes:
    """A stamped scalar (measurement or f*_k) as Temperature, variance 0."""
    return _head(k, dt_ns, frame, 8) + _f64s(2).pack(float(value), 0.0)


def _temperature(raw: bytes) -> tuple[int, int, tuple[float, ...]]:
    """(stamp seconds, nanoseconds, (temperature, variance)) of a Temperature."""
    got = _floats(raw, 2)
    if got is None:
        msg = _decode(raw, topics.MEASUREMENT_TYPE)
        got = (msg.header.stamp.sec, msg.header.stamp.nanosec,
               (float(msg.temperature), float(msg.variance)))
    return got


def decode_scalar(raw: bytes, dt_ns: int) -> tuple[int, float]:
    """(iteration, value) of a Temperature."""
    sec, nanosec, (value, _) = _temperature(raw)
    return _iteration(sec, nanosec, dt_ns), value


def encode_no_reading(k: int, dt_ns: int) -> bytes:
    """The measurement of a sensor that has no reading at iteration k (lost, or invalid):
    ``temperature`` NaN and ``variance`` +inf, "a value of infinite uncertainty". The
    field sends it instead of nothing, so that the lockstep need not wait out a timeout
    for every lost reading; the agents take it as a missing value."""
    return _head(k, dt_ns, topics.WORLD_FRAME, 8) + _f64s(2).pack(math.nan, math.inf)


def decode_measurement(raw: bytes, dt_ns: int, what: str = "measurement") -> tuple[int, float]:
    """(iteration, reading) of an agent's measurement: a finite reading within
    :data:`MAX_READING`, or NaN for the "no reading" message of :func:`encode_no_reading`.

    Raises:
        ConversionError: For bytes that are not the message, an off-grid stamp, or any
            other non-finite or implausible value (refused, not heard).
    """
    sec, nanosec, (y, variance) = _temperature(raw)
    k = _iteration(sec, nanosec, dt_ns)
    if math.isnan(y) and math.isinf(variance) and variance > 0:
        return k, math.nan
    check_reading(y, f"{what} at iteration {k}")
    return k, y


# -- /agent_i/proximity: geometry_msgs/msg/PoseArray --------------------------------------

def encode_proximity(rel: npt.ArrayLike, k: int, dt_ns: int, agent: int) -> bytes:
    """Range reading: relative positions (s, d) as a PoseArray in frame ``agent_i``,
    orientations the identity."""
    arr = np.asarray(rel, dtype=np.float64)
    rows = arr.reshape(-1, arr.shape[-1]) if arr.size else np.zeros((0, 3))
    if rows.shape[1] not in (2, 3):
        raise ConversionError(f"only d = 2 or 3 fit a geometry message, got d = {rows.shape[1]}")
    poses = np.zeros((rows.shape[0], 7), dtype="<f8")  # position, orientation the identity
    poses[:, :rows.shape[1]] = rows
    poses[:, 6] = 1.0
    head = _head(k, dt_ns, topics.agent_frame(agent), 4) + _U32.pack(rows.shape[0])
    if rows.shape[0]:
        head += bytes(_padding(len(head), 8))
    return head + poses.tobytes()


def decode_proximity(raw: bytes, dimension: int, dt_ns: int) -> tuple[int, FloatArray]:
    """(iteration, relative positions (s, d)) of a range reading."""
    body = _body(raw, 4)
    flat: tuple[float, ...] | list[float] | None = None
    if body is not None and len(raw) >= body[2] + 4:
        sec, nanosec, at = body
        count = _U32.unpack_from(raw, at)[0]
        at += 4
        if count:
            at += _padding(at, 8)
        if count <= TYPESTORE.max_sequence_length and _fits(raw, at + 56 * count):
            flat = _f64s(7 * count).unpack_from(raw, at)  # each pose: position, orientation
    if flat is None:
        msg = _decode(raw, topics.PROXIMITY_TYPE)
        sec, nanosec, count = msg.header.stamp.sec, msg.header.stamp.nanosec, len(msg.poses)
        flat = [c for p in msg.poses for c in (p.position.x, p.position.y, p.position.z,
                                               0.0, 0.0, 0.0, 0.0)]
    if dimension == 2 and any(flat[2::7]):  # z ≠ 0 (NaN included)
        raise ConversionError("a 2-D range reading has poses with z ≠ 0")
    k = _iteration(sec, nanosec, dt_ns)
    return k, np.array(flat, dtype=np.float64).reshape(count, 7)[:, :dimension].copy()


def proximity_bytes(poses: int, agent: int) -> int:
    """Size of the CDR of a range reading of ``poses`` poses from agent ``agent`` (stamps
    are fixed-size): a reading longer than that of all other agents is refused unread."""
    return len(encode_proximity(np.zeros((poses, 3)), 0, 1, agent))


# -- /agent_i/cmd_vel: geometry_msgs/msg/TwistStamped -------------------------------------

def encode_command(u: npt.ArrayLike, k: int, dt: float, dt_ns: int) -> bytes:
    """The command u_k as TwistStamped with linear = u / dt, in frame ``world``."""
    a, b, c = _xyz(velocity_command(np.asarray(u, dtype=np.float64).reshape(-1), dt))
    return _head(k, dt_ns, topics.WORLD_FRAME, 8) + _f64s(6).pack(a, b, c, 0.0, 0.0, 0.0)


def decode_command(raw: bytes, dimension: int, dt: float, dt_ns: int) -> tuple[int, FloatArray]:
    """(iteration, displacement u_k = linear · dt) of a command."""
    got = _floats(raw, 6)
    if got is None:
        msg = _decode(raw, topics.COMMAND_TYPE)
        v = msg.twist.linear
        got = msg.header.stamp.sec, msg.header.stamp.nanosec, (v.x, v.y, v.z)
    sec, nanosec, v = got
    return _iteration(sec, nanosec, dt_ns), displacement(np.array(v[:dimension]), dt)


# -- /clock: rosgraph_msgs/msg/Clock -------------------------------------------------------

def encode_clock(k: int, dt_ns: int) -> bytes:
    return _LE + _STAMP.pack(*_stamp_parts(k, dt_ns))


# -- /agent_i/telemetry: sensor_msgs/msg/JointState ----------------------------------------

def encode_telemetry(values: dict[str, float], grad_est: npt.ArrayLike,
                     grad_phi: npt.ArrayLike, k: int, dt_ns: int, agent: int,
                     extra: dict[str, float] | None = None) -> bytes:
    """Telemetry of one step as a JointState (names: :func:`topics.telemetry_names`, then
    those of ``extra``, in ``position``; ``velocity`` and ``effort`` empty)."""
    ge = np.asarray(grad_est, dtype=np.float64).reshape(-1)
    gp = np.asarray(grad_phi, dtype=np.float64).reshape(-1)
    extra = extra or {}
    position = [float(values[n]) for n in topics.TELEMETRY_SCALARS] + ge.tolist() + gp.tolist()
    position += [float(v) for v in extra.values()]
    names = _joint_names(topics.agent_frame(agent), ge.shape[0], tuple(extra), len(position))
    return (_LE + _STAMP.pack(*_stamp_parts(k, dt_ns)) + names
            + _f64s(len(position)).pack(*position) + _EMPTY_EFFORTS)


#: A JointState's empty velocity and effort, after its position (which ends aligned).
_EMPTY_EFFORTS = bytes(8)


@functools.cache
def _joint_names(frame: str, d: int, extra: tuple[str, ...], count: int) -> bytes:
    """A telemetry JointState's bytes from its frame_id to its ``count`` position
    values: the frame, the names and the count, padded to the first float64."""
    names = [*topics.telemetry_names(d), *extra]
    out = bytearray(_LE + bytes(8) + _frame(frame, 4) + _U32.pack(len(names)))
    for name in names:
        out += bytes(_padding(len(out), 4))
        text = name.encode() + b"\0"
        out += _U32.pack(len(text)) + text
    out += bytes(_padding(len(out), 4)) + _U32.pack(count)
    if count:
        out += bytes(_padding(len(out), 8))
    return bytes(out[12:])


def telemetry_values(msg: Any) -> dict[str, float]:
    """Telemetry as name → value, from a decoded JointState (rclpy's or rosbags')."""
    return dict(zip(msg.name, (float(v) for v in msg.position), strict=True))


# -- /markers: visualization_msgs/msg/MarkerArray ------------------------------------------

#: The hub's markers: (namespace, id, Marker type, scale, RGBA) of the agents (a sphere
#: list), the formation's edges (a line list) and, once it is known, the minimiser.
_MARKER_STYLE = {
    "agents": ("agents", 0, 7, 0.6, (0.1, 0.4, 0.9, 1.0)),      # SPHERE_LIST
    "edges": ("edges", 1, 5, 0.08, (0.3, 0.3, 0.3, 1.0)),       # LINE_LIST
    "minimiser": ("minimiser", 2, 2, 0.8, (1.0, 0.8, 0.0, 1.0)),  # SPHERE
}


class MarkerEncoder:
    """The hub's ``/markers`` of iteration k as CDR: every agent (a sphere list), the
    formation's edges (a line list between their agents) and the minimiser x*_k (a sphere,
    once the field has said it), in frame ``world``.

    Only the stamps and coordinates change from one iteration to the next, so each of the
    two layouts (with and without the minimiser) is serialised once, by rosbags, and an
    iteration writes its stamps and points into a copy: about 10 µs against 200 µs for
    building rclpy's messages and ``serialize_message`` (``python -m bench``). The tests
    check the bytes against rclpy's.

    Args:
        n: Agents.
        edges: The formation's edges (i, j).
        dimension: d (2: z = 0).
        dt_ns: dt in nanoseconds.
    """

    def __init__(self, n: int, edges: list[tuple[int, int]], dimension: int,
                 dt_ns: int) -> None:
        if dimension not in (2, 3):
            raise ConversionError(f"only d = 2 or 3 fit a marker, got d = {dimension}")
        self.n, self.d, self.dt_ns = n, dimension, dt_ns
        #: The agent at each point of the edges' line list.
        self.ends = np.array([a for e in edges for a in e], dtype=np.intp)
        self._layouts = {star: self._layout(star) for star in (False, True)}

    def _layout(self, star: bool) -> tuple[bytearray, list[int], int, int, int]:
        """The CDR of the layout with sentinel stamps and points, and where they sit."""
        # Distinct sentinels: each found exactly once in the bytes gives its offset.
        count = self.n + len(self.ends) + 1
        sentinel = [float(np.ldexp(1.0 + p / 4096, -1000)) for p in range(count * 3)]

        def pt(p: int) -> Any:
            return _Point(x=sentinel[3 * p], y=sentinel[3 * p + 1], z=sentinel[3 * p + 2])

        markers = []
        names = ["agents", "edges", *(["minimiser"] if star else [])]
        for m, name in enumerate(names):
            ns, mid, kind, scale, rgba = _MARKER_STYLE[name]
            first = 0 if m == 0 else self.n if m == 1 else self.n + len(self.ends)
            size = self.n if m == 0 else len(self.ends) if m == 1 else 0
            pose = _Pose(position=pt(first) if name == "minimiser" else _Point(x=0.0, y=0.0, z=0.0),
                         orientation=_IDENTITY)
            markers.append(_T["visualization_msgs/msg/Marker"](
                header=_Header(stamp=_Time(sec=0x5A5A0000 + m, nanosec=0x5A5A0100 + m),
                               frame_id=topics.WORLD_FRAME),
                ns=ns, id=mid, type=kind, action=0, pose=pose,
                scale=_Vector3(x=scale, y=scale, z=scale),
                color=_T["std_msgs/msg/ColorRGBA"](r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
                lifetime=_T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
                frame_locked=False, points=[pt(first + p) for p in range(size)], colors=[],
                texture_resource="", texture=_T["sensor_msgs/msg/CompressedImage"](
                    header=_Header(stamp=_Time(sec=0, nanosec=0), frame_id=""), format="",
                    data=np.zeros(0, np.uint8)),
                uv_coordinates=[], text="", mesh_resource="",
                mesh_file=_T["visualization_msgs/msg/MeshFile"](filename="",
                                                                data=np.zeros(0, np.uint8)),
                mesh_use_embedded_materials=False))
        raw = bytearray(_encode(_T[topics.MARKERS_TYPE](markers=markers), topics.MARKERS_TYPE))

        def find(blob: bytes) -> int:
            at = raw.find(blob)
            if at < 0 or raw.find(blob, at + 1) >= 0:
                raise RuntimeError("marker template: a sentinel is missing or repeated")
            return at

        stamps = [find(struct.pack("<iI", 0x5A5A0000 + m, 0x5A5A0100 + m))
                  for m in range(len(names))]
        # Where the first point of each group sits (-1: the group is empty).
        firsts = ((0, self.n), (self.n, len(self.ends)), (self.n + len(self.ends), int(star)))
        at = [find(struct.pack("<d", sentinel[3 * p])) if size else -1 for p, size in firsts]
        return raw, stamps, at[0], at[1], at[2]

    def encode(self, k: int, x: FloatArray, x_star: FloatArray | None = None) -> bytes:
        """The MarkerArray of iteration k: positions x (n, d), minimiser x_star (d,) or None."""
        raw, stamps, agents_at, edges_at, star_at = self._layouts[x_star is not None]
        out = bytearray(raw)
        sec, nanosec = _stamp_parts(k, self.dt_ns)
        for at in stamps:
            struct.pack_into("<iI", out, at, sec, nanosec)
        xyz = np.zeros((self.n, 3), dtype="<f8")  # CDR little-endian, as the template
        xyz[:, :self.d] = x
        if agents_at >= 0:
            out[agents_at:agents_at + 24 * self.n] = xyz.tobytes()
        if edges_at >= 0:
            out[edges_at:edges_at + 24 * len(self.ends)] = xyz[self.ends].tobytes()
        if x_star is not None:
            struct.pack_into("<3d", out, star_at, *_xyz(np.asarray(x_star, dtype=np.float64)))
        return bytes(out)
