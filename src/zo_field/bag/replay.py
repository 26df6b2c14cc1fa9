"""``zo-replay BAG``: republish a bag's topics with their recorded timing, as raw CDR bytes.

Like ``ros2 bag play``, with its flag names and meanings: each message is published at
``start + (log_time − first_log_time) / rate`` with the bytes recorded (no
re-serialisation) and the QoS recorded in ``metadata.yaml`` (reliable, volatile,
keep_last(16) when absent). ``-r/--rate``, ``--start-offset`` (s from the bag's start),
``--playback-duration`` (s), ``--topics``, ``--exclude-topics``, ``-l/--loop`` and
``--clock [HZ]`` (a /clock at HZ, default 40, carrying the playback time: the recorded
receive time of the current position) mean what they mean there. As there, the recorded
``/clock`` (the run's simulated time k·dt, which sim-time nodes follow) is replayed like any
topic; exclude it (``--exclude-topics /clock``) to replay beside a live hub.

Differences: with ``--clock`` the recorded ``/clock`` is left out (two clocks would fight;
``ros2 bag play`` publishes both). ``--wait`` (s, default 10) waits before the first message
until every subscriber present in the graph for a replayed topic has matched (``ros2 bag
play`` has ``--delay`` instead). Not implemented: services, remapping, QoS overrides,
keyboard controls, ``--start-paused``.

It reports per topic how many messages it sent and how far behind schedule it fell.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rosbags.highlevel import AnyReader

from zo_field.bag.recorder import metadata_qos
from zo_msgs_py import topics
from zo_msgs_py.convert import TYPESTORE


def message_class(msgtype: str) -> type:
    """The Python class of ``pkg/msg/Type``.

    Raises:
        ValueError: If the type cannot be imported.
    """
    try:
        pkg, kind, name = msgtype.split("/")
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)  # type: ignore[no-any-return]
    except (ValueError, ImportError, AttributeError) as exc:
        raise ValueError(f"message type {msgtype!r} is not importable: {exc}") from exc


def recorded_qos(bag: Path) -> dict[str, QoSProfile]:
    """The offered QoS of each topic, as rclpy profiles (from ``metadata.yaml``)."""
    return {topic: spec.profile for topic, spec in metadata_qos(bag).items()}


class _ClockTicker:
    """/clock at a fixed rate carrying the playback time, as ``ros2 bag play --clock``."""

    def __init__(self, node: Node, hz: float, rate: float) -> None:
        from rosgraph_msgs.msg import Clock

        self.msg = Clock()
        self.pub = node.create_publisher(Clock, topics.CLOCK, 1)
        self.period, self.rate = 1.0 / hz, rate
        self.next = time.monotonic()

    def until(self, due: float, wall0: float, t0: int) -> int:
        """Publish every tick before ``due`` (wall time); return how many."""
        sent = 0
        while self.next <= due:
            now = time.monotonic()
            if self.next > now:
                time.sleep(self.next - now)
            playback = t0 + int((self.next - wall0) * self.rate * 1e9)
            self.msg.clock.sec, self.msg.clock.nanosec = divmod(max(playback, 0), 10**9)
            self.pub.publish(self.msg)
            self.next += self.period
            sent += 1
        return sent


@dataclass
class ReplayReport:
    """What a replay sent."""

    sent: dict[str, int] = field(default_factory=dict)
    max_late_s: float = 0.0
    seconds: float = 0.0
    unmatched: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {"sent": self.sent, "messages": sum(self.sent.values()),
                "max_late_s": self.max_late_s, "seconds": self.seconds,
                "topics_without_subscribers": self.unmatched}


def selected(name: str, include: list[str] | None, exclude: list[str],
             clock_hz: float | None) -> bool:
    """Whether a recorded topic is replayed (the module docstring gives the rules)."""
    if name == topics.CLOCK and clock_hz is not None:
        return False  # the generated /clock replaces it
    if include and name not in include:
        return False
    return name not in exclude


def replay(node: Node, bag: Path, *, rate: float = 1.0, start: float = 0.0,
           end: float | None = None, include: list[str] | None = None,
           exclude: list[str] | None = None, loop: bool = False,
           clock_hz: float | None = None, wait: float = 10.0, log: Any = None) -> ReplayReport:
    """Republish ``bag`` from ``node`` (see the module docstring).

    Raises:
        ValueError: For a bad rate or offset, naming the value.
    """
    if not rate > 0:
        raise ValueError(f"rate must be > 0, got {rate}")
    if start < 0 or (end is not None and end <= start):
        raise ValueError(f"need 0 ≤ start < end, got start {start}, end {end}")
    if clock_hz is not None and not clock_hz > 0:
        raise ValueError(f"--clock must be > 0 Hz, got {clock_hz}")
    qos = recorded_qos(bag)
    report = ReplayReport()
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        conns = [c for c in reader.connections
                 if selected(c.topic, include, exclude or [], clock_hz)]
        if not conns:
            return report
        pubs = {}
        for c in conns:
            if c.topic not in pubs:
                profile = qos.get(c.topic, QoSProfile(depth=16))
                pubs[c.topic] = node.create_publisher(message_class(c.msgtype), c.topic, profile)
        _wait_for_subscribers(node, pubs, wait)
        report.unmatched = sorted(t for t, p in pubs.items() if p.get_subscription_count() == 0)
        t0 = reader.start_time + int(start * 1e9)
        t1 = reader.end_time if end is None else reader.start_time + int(end * 1e9)
        began = time.monotonic()
        ticker = None
        if clock_hz is not None:
            ticker = _ClockTicker(node, clock_hz, rate)
            report.sent[topics.CLOCK] = 0
        while _play_once(node, reader.messages(connections=conns, start=t0, stop=t1 + 1),
                         pubs, t0, rate, ticker, report) and loop:
            if log is not None:
                log(f"zo-replay: looping; {sum(report.sent.values())} messages so far")
        report.seconds = time.monotonic() - began
    return report


def _wait_for_subscribers(node: Node, pubs: dict[str, Any], wait: float) -> None:
    """Until every subscriber in the graph matched its publisher, or ``wait`` seconds."""
    deadline = time.monotonic() + wait
    while time.monotonic() < deadline:
        matched = [t for t, p in pubs.items()
                   if p.get_subscription_count() >= node.count_subscribers(t) > 0]
        waiting = [t for t, p in pubs.items()
                   if p.get_subscription_count() < node.count_subscribers(t)]
        if matched and not waiting:
            return
        time.sleep(0.02)


def _play_once(node: Node, messages: Any, pubs: dict[str, Any], t0: int, rate: float,
               ticker: _ClockTicker | None, report: ReplayReport) -> bool:
    """Publish the selected messages once, on the recorded timing scaled by ``rate``;
    returns False if ROS shut down meanwhile."""
    wall0 = time.monotonic()
    for con, stamp, raw in messages:
        due = wall0 + (stamp - t0) / 1e9 / rate
        now = time.monotonic()
        if ticker is not None:
            report.sent[topics.CLOCK] += ticker.until(due, wall0, t0)
            now = time.monotonic()
        if due > now:
            time.sleep(due - now)
        else:
            report.max_late_s = max(report.max_late_s, now - due)
        if not rclpy.ok(context=node.context):
            return False
        pubs[con.topic].publish(bytes(raw))
        report.sent[con.topic] = report.sent.get(con.topic, 0) + 1
    return True


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    p = argparse.ArgumentParser(prog="zo-replay", description=__doc__.splitlines()[0])
    p.add_argument("bag", type=Path)
    p.add_argument("-r", "--rate", type=float, default=1.0,
                   help="speed factor (2 = twice as fast)")
    p.add_argument("--start-offset", type=float, default=0.0,
                   help="start this many seconds after the bag's start")
    p.add_argument("--playback-duration", type=float, default=None,
                   help="play this many seconds of the bag")
    p.add_argument("--topics", nargs="+", default=None, help="only these topics")
    p.add_argument("--exclude-topics", nargs="+", default=[], help="not these topics")
    p.add_argument("-l", "--loop", action="store_true")
    p.add_argument("--clock", type=float, nargs="?", const=40.0, default=None, metavar="HZ",
                   help="publish /clock at HZ (default 40) with the playback time, instead "
                        "of the recorded /clock")
    p.add_argument("--wait", type=float, default=10.0,
                   help="seconds to wait for subscribers to match before the first message")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    args = p.parse_args(rclpy.utilities.remove_ros_args(args=argv)[1:])
    if not (args.bag / "bag.mcap").exists() and not list(args.bag.glob("*.mcap")):
        print(f"zo-replay: no MCAP file in {str(args.bag)!r}", file=sys.stderr)
        return 2
    rclpy.init(args=argv)
    node = Node("replay")
    try:
        end = (None if args.playback_duration is None
               else args.start_offset + args.playback_duration)
        rep = replay(node, args.bag, rate=args.rate, start=args.start_offset, end=end,
                     include=args.topics, exclude=args.exclude_topics, loop=args.loop,
                     clock_hz=args.clock, wait=args.wait, log=print)
    except ValueError as exc:
        print(f"zo-replay: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    if args.json:
        print(json.dumps(rep.as_dict(), indent=2))
    else:
        print(f"zo-replay: sent {sum(rep.sent.values())} messages on {len(rep.sent)} topics in "
              f"{rep.seconds:.2f} s (at most {rep.max_late_s * 1e3:.1f} ms behind schedule)")
        for t, n in sorted(rep.sent.items()):
            print(f"  {t}  {n}")
        if rep.unmatched:
            print(f"  no subscriber matched: {', '.join(rep.unmatched)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
