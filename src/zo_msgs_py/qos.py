"""QoS of the system: one representation, :class:`Qos`, and the named profiles.

A :class:`Qos` is what every part needs to know of a topic's QoS: the nodes build their
rclpy profile from it (:attr:`Qos.profile`), the recorder writes it as rosbag2's
``offered_qos_profiles`` (:meth:`Qos.as_rosbag2`), and replay reads it back
(:meth:`Qos.from_rosbag2`). Deadline, lifespan and lease duration are always the RMW
default, liveliness automatic.

* :data:`LOCKSTEP`: poses, measurements, range readings, commands, telemetry and ground
  truth. Reliable, because the lockstep waits for every message of an iteration; volatile,
  because a late joiner must not act on old iterations. Depth 64: a node never runs more
  than one iteration ahead, but a reader keeps the newest ``depth`` messages of all the
  topic's writers together, and a burst of junk from another publisher arriving before the
  node takes the real message pushes it out for good (KEEP_LAST). Measured: one real
  message and 20 of another publisher's, taken after both: depth 16 keeps 16 of the junk
  and loses the real one, depth 64 keeps all 21. With depth 16 the hostile test's flood
  (7 messages per topic per iteration) cost an agent an input in both CI runs of
  2026-12-15. A flood of more than 64 within the time a node takes one message still can.
* :data:`LOCKSTEP_INPUTS`: what the hub and the field offer the agents (poses, range
  readings, measurements) in a run with catch-up (``zo-launch --catch-up``, by default from
  16 node processes): :data:`LOCKSTEP`, but transient local. It costs the default run about
  a tenth of its rate (:data:`zo_field.launch.stall.CATCH_UP_PROCESSES`), so a small run
  offers :data:`LOCKSTEP`. An agent's readers stay
  volatile, so an ordinary late joiner gets nothing old and a volatile publisher (``ros2
  topic pub``) still matches them. Only an agent started with ``--catch-up`` (the
  launcher's replacement for one that heard nothing of iteration 0,
  :mod:`zo_field.launch.stall`) asks for transient local, and so gets the iteration in
  progress, sent before it existed. A volatile reader asks nothing of a transient local
  writer's history, so the lockstep's deliveries do not change.
* :data:`CLOCK`: reliable, depth 1; compatible with rclpy's own best-effort /clock
  subscription (use_sim_time).
* :data:`MARKERS`: reliable, depth 4, for Foxglove and RViz.
* :data:`DIAGNOSTICS`: reliable, depth 64 (readiness heartbeats and fault events).
* :data:`ROSOUT`, :data:`PARAMETER_EVENTS`: what the hub records them with; rcl's own
  profiles (rosout: reliable, transient local, depth 1000, so the log lines written before
  the hub joined arrive too; parameter events: reliable, volatile, depth 1000).

Importing this module loads no ROS; the first use of :attr:`Qos.profile` imports rclpy.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rclpy.qos import QoSProfile

RELIABILITIES = ("reliable", "best_effort")
DURABILITIES = ("volatile", "transient_local")


@dataclass(frozen=True)
class Qos:
    """A topic's QoS: keep-last history of ``depth``, a reliability and a durability."""

    depth: int
    reliability: str = "reliable"
    durability: str = "volatile"

    def __post_init__(self) -> None:
        if self.reliability not in RELIABILITIES:
            raise ValueError(f"QoS reliability must be one of {RELIABILITIES}, "
                             f"got {self.reliability!r}")
        if self.durability not in DURABILITIES:
            raise ValueError(f"QoS durability must be one of {DURABILITIES}, "
                             f"got {self.durability!r}")
        if self.depth < 1:
            raise ValueError(f"QoS depth must be ≥ 1, got {self.depth!r}")

    @functools.cached_property
    def profile(self) -> QoSProfile:
        """The rclpy profile (built once)."""
        from rclpy.duration import Duration
        from rclpy.qos import (
            DurabilityPolicy,
            HistoryPolicy,
            LivelinessPolicy,
            QoSProfile,
            ReliabilityPolicy,
        )

        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=self.depth,
            reliability=ReliabilityPolicy[self.reliability.upper()],
            durability=DurabilityPolicy[self.durability.upper()],
            liveliness=LivelinessPolicy.AUTOMATIC, deadline=Duration(), lifespan=Duration(),
            liveliness_lease_duration=Duration())

    def as_rosbag2(self) -> dict[str, Any]:
        """The rosbag2 ``offered_qos_profiles`` entry (durations 0: the RMW default)."""
        def zero() -> dict[str, int]:  # fresh dicts: no YAML anchors in the output
            return {"sec": 0, "nsec": 0}
        return {
            "history": "keep_last", "depth": self.depth, "reliability": self.reliability,
            "durability": self.durability, "deadline": zero(), "lifespan": zero(),
            "liveliness": "automatic", "liveliness_lease_duration": zero(),
            "avoid_ros_namespace_conventions": False,
        }

    @classmethod
    def from_rosbag2(cls, entry: dict[str, Any]) -> Qos:
        """The inverse of :meth:`as_rosbag2`, lenient as a reader of other tools' bags
        must be: unknown policies read as the defaults."""
        rel = str(entry.get("reliability", "reliable")).lower()
        dur = str(entry.get("durability", "volatile")).lower()
        return cls(max(1, int(entry.get("depth", 16))),
                   rel if rel in RELIABILITIES else "reliable",
                   dur if dur in DURABILITIES else "volatile")

    def describe(self) -> str:
        """Short human description, e.g. ``reliable, volatile, keep_last(16)``."""
        return f"{self.reliability}, {self.durability}, keep_last({self.depth})"


LOCKSTEP = Qos(64)
LOCKSTEP_INPUTS = Qos(64, durability="transient_local")
CLOCK = Qos(1)
MARKERS = Qos(4)
DIAGNOSTICS = Qos(64)
ROSOUT = Qos(1000, durability="transient_local")
PARAMETER_EVENTS = Qos(1000)
