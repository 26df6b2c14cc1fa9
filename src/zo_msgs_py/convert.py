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
import struct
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


def check_position(x: FloatArray, what: str, k: int | None = None) -> None:
    """Refuse a position (or relative positions) that is not finite or beyond
    :data:`MAX_COORDINATE`.

    Raises:
        ConversionError: Naming ``what`` (and the iteration ``k``, if given: the text is
            put together only then, since this runs for every message) and the value.
    """
    # Plain floats: the positions are a few coordinates, and one numpy reduction costs
    # more than the whole loop (0.6 µs against 5.5 µs for a 2-D pose).
    coordinates = x.ravel().tolist()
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
