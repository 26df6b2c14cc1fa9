"""Typed converters between messages and numpy arrays (no rclpy.init needed).

Simulated time: iteration k is stamped k · dt; :func:`stamp_of` and :func:`iteration_of`
convert exactly through integer nanoseconds, so dt = 0.1 gives k · 100 000 000 ns.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, PointStamped, Pose, PoseArray, TwistStamped, Vector3
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, Temperature

from zo_agent.step import displacement, velocity_command
from zo_msgs_py import topics

FloatArray = npt.NDArray[np.float64]


class ConversionError(ValueError):
    """A message cannot be converted (wrong dimension, bad stamp)."""


def dt_nanoseconds(dt: float) -> int:
    """dt in integer nanoseconds (> 0)."""
    ns = round(dt * 1e9)
    if ns <= 0:
        raise ConversionError(f"dt must be at least 1 ns, got {dt!r}")
    return ns


def stamp_of(k: int, dt_ns: int) -> Time:
    """The stamp of iteration k: k · dt."""
    if k < 0:
        raise ConversionError(f"iteration must be ≥ 0, got {k}")
    total = k * dt_ns
    return Time(sec=total // 1_000_000_000, nanosec=total % 1_000_000_000)


def iteration_of(stamp: Time, dt_ns: int) -> int:
    """The iteration a stamp belongs to.

    Raises:
        ConversionError: If the stamp is not a whole number of dt.
    """
    total = stamp.sec * 1_000_000_000 + stamp.nanosec
    k, rem = divmod(total, dt_ns)
    if rem != 0 or k < 0:
        raise ConversionError(f"stamp {stamp.sec}.{stamp.nanosec:09d} is not an iteration "
                              f"of dt = {dt_ns} ns")
    return int(k)


def _xyz(v: FloatArray) -> tuple[float, float, float]:
    d = v.shape[0]
    if d not in (2, 3):
        raise ConversionError(f"only d = 2 or 3 fit a geometry message, got d = {d}")
    return float(v[0]), float(v[1]), float(v[2]) if d == 3 else 0.0


def point_msg(x: npt.ArrayLike, k: int, dt_ns: int,
              frame: str = topics.WORLD_FRAME) -> PointStamped:
    """A position of iteration k as PointStamped (z = 0 in 2-D)."""
    a, b, c = _xyz(np.asarray(x, dtype=np.float64).reshape(-1))
    msg = PointStamped()
    msg.header.stamp = stamp_of(k, dt_ns)
    msg.header.frame_id = frame
    msg.point = Point(x=a, y=b, z=c)
    return msg


def point_array(msg: PointStamped, dimension: int) -> FloatArray:
    """The first ``dimension`` coordinates of a PointStamped."""
    p = msg.point
    return np.array((p.x, p.y, p.z)[:dimension], dtype=np.float64)


def scalar_msg(value: float, k: int, dt_ns: int, frame: str = topics.WORLD_FRAME) -> Temperature:
    """A stamped scalar (measurement or f*_k) as sensor_msgs/Temperature."""
    msg = Temperature()
    msg.header.stamp = stamp_of(k, dt_ns)
    msg.header.frame_id = frame
    msg.temperature = float(value)
    msg.variance = 0.0
    return msg


def scalar_value(msg: Temperature) -> float:
    return float(msg.temperature)


def proximity_msg(rel: npt.ArrayLike, k: int, dt_ns: int, agent: int) -> PoseArray:
    """Range reading: relative positions (s, d) as a PoseArray in frame ``agent_i``."""
    arr = np.asarray(rel, dtype=np.float64)
    msg = PoseArray()
    msg.header.stamp = stamp_of(k, dt_ns)
    msg.header.frame_id = topics.agent_frame(agent)
    poses = []
    for row in (arr.reshape(-1, arr.shape[-1]) if arr.size else ()):
        a, b, c = _xyz(row)
        pose = Pose()
        pose.position = Point(x=a, y=b, z=c)
        poses.append(pose)  # orientation stays the identity quaternion
    msg.poses = poses
    return msg


def proximity_array(msg: PoseArray, dimension: int) -> FloatArray:
    """Relative positions (s, d) from a range reading."""
    out = np.empty((len(msg.poses), dimension))
    for r, pose in enumerate(msg.poses):
        p = pose.position
        out[r] = (p.x, p.y, p.z)[:dimension]
    return out


def command_msg(u: npt.ArrayLike, k: int, dt: float, dt_ns: int) -> TwistStamped:
    """The command u_k as TwistStamped with linear = u / dt, in frame ``world``."""
    a, b, c = _xyz(velocity_command(np.asarray(u, dtype=np.float64).reshape(-1), dt))
    msg = TwistStamped()
    msg.header.stamp = stamp_of(k, dt_ns)
    msg.header.frame_id = topics.WORLD_FRAME
    msg.twist.linear = Vector3(x=a, y=b, z=c)
    return msg


def command_step(msg: TwistStamped, dt: float, dimension: int) -> FloatArray:
    """The displacement u_k = linear · dt of a command."""
    v = msg.twist.linear
    return displacement(np.array((v.x, v.y, v.z)[:dimension], dtype=np.float64), dt)


def clock_msg(k: int, dt_ns: int) -> Clock:
    return Clock(clock=stamp_of(k, dt_ns))


def telemetry_msg(values: dict[str, float], grad_est: npt.ArrayLike, grad_phi: npt.ArrayLike,
                  k: int, dt_ns: int, agent: int) -> JointState:
    """Telemetry of one step as a JointState (names: :func:`topics.telemetry_names`)."""
    ge = np.asarray(grad_est, dtype=np.float64).reshape(-1)
    gp = np.asarray(grad_phi, dtype=np.float64).reshape(-1)
    msg = JointState()
    msg.header.stamp = stamp_of(k, dt_ns)
    msg.header.frame_id = topics.agent_frame(agent)
    msg.name = topics.telemetry_names(ge.shape[0])
    msg.position = [float(values[n]) for n in topics.TELEMETRY_SCALARS] + [
        float(v) for v in (*ge, *gp)]
    return msg


def telemetry_values(msg: JointState) -> dict[str, float]:
    """Telemetry as a name → value mapping."""
    return dict(zip(msg.name, (float(v) for v in msg.position), strict=True))

