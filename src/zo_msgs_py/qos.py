"""QoS profiles of the system, named and built field by field.

* :data:`LOCKSTEP`: poses, measurements, range readings, commands, telemetry and ground
  truth. Reliable, because the lockstep waits for every message of an iteration; volatile,
  because a late joiner must not act on old iterations; depth 16, enough for the few
  iterations that can be in flight (a node never runs more than one iteration ahead).
* :data:`CLOCK`: reliable, depth 1; compatible with rclpy's own best-effort /clock
  subscription (use_sim_time).
* :data:`MARKERS`: reliable, depth 4, for Foxglove and RViz.
* :data:`DIAGNOSTICS`: reliable, depth 64 (readiness heartbeats and fault events).
* :data:`ROSOUT`, :data:`PARAMETER_EVENTS`: what the hub records them with; rcl's own
  profiles (rosout: reliable, transient local, depth 1000, so the log lines written before
  the hub joined arrive too; parameter events: reliable, volatile, depth 1000).
"""

from __future__ import annotations

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)


def _profile(depth: int, reliability: ReliabilityPolicy,
             durability: DurabilityPolicy = DurabilityPolicy.VOLATILE) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=reliability,
        durability=durability,
        liveliness=LivelinessPolicy.AUTOMATIC,
        deadline=Duration(),
        lifespan=Duration(),
        liveliness_lease_duration=Duration(),
    )


LOCKSTEP = _profile(16, ReliabilityPolicy.RELIABLE)
CLOCK = _profile(1, ReliabilityPolicy.RELIABLE)
MARKERS = _profile(4, ReliabilityPolicy.RELIABLE)
DIAGNOSTICS = _profile(64, ReliabilityPolicy.RELIABLE)
ROSOUT = _profile(1000, ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)
PARAMETER_EVENTS = _profile(1000, ReliabilityPolicy.RELIABLE)


def describe(profile: QoSProfile) -> str:
    """Short human description, e.g. ``reliable, volatile, keep_last(16)``."""
    return (f"{profile.reliability.name.lower()}, {profile.durability.name.lower()}, "
            f"{profile.history.name.lower()}({profile.depth})")
