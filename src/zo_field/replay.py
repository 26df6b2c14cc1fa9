"""``zo-replay BAG``: republish a bag's topics with their recorded timing, as raw CDR bytes.

Like ``ros2 bag play`` for this system: each message is published at
``start + (log_time − first_log_time) / rate`` with the bytes recorded (no
re-serialisation) and the QoS recorded in ``metadata.yaml`` (reliable, volatile,
keep_last(16) when absent). Before the first message it waits, up to ``--wait`` seconds,
until every subscriber present in the graph for a replayed topic has matched its publisher
(and at least one subscriber exists). Options: ``--rate``, ``--start``/``--end`` offsets in
seconds from the bag's start, ``--topics`` / ``--exclude``, ``--loop``, and ``--clock``:
``/clock`` is only republished with ``--clock`` (so a replay does not fight a live hub), and
then carries the recorded simulation time, which sim-time nodes follow.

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
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader

from zo_field.recorder import metadata_qos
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
    return {
        topic: QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=spec.depth,
            reliability=(ReliabilityPolicy.BEST_EFFORT if spec.reliability == "best_effort"
                         else ReliabilityPolicy.RELIABLE),
            durability=(DurabilityPolicy.TRANSIENT_LOCAL
                        if spec.durability == "transient_local" else DurabilityPolicy.VOLATILE))
        for topic, spec in metadata_qos(bag).items()
    }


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


def selected(name: str, include: list[str] | None, exclude: list[str], clock: bool) -> bool:
    if name == topics.CLOCK and not clock:
        return False
    if include and name not in include and not (clock and name == topics.CLOCK):
        return False
    return name not in exclude


def replay(node: Node, bag: Path, *, rate: float = 1.0, start: float = 0.0,
           end: float | None = None, include: list[str] | None = None,
           exclude: list[str] | None = None, loop: bool = False, clock: bool = False,
           wait: float = 10.0, log: Any = None) -> ReplayReport:
    """Republish ``bag`` from ``node`` (see the module docstring).

    Raises:
        ValueError: For a bad rate or offset, naming the value.
    """
    if not rate > 0:
        raise ValueError(f"rate must be > 0, got {rate}")
    if start < 0 or (end is not None and end <= start):
        raise ValueError(f"need 0 ≤ start < end, got start {start}, end {end}")
    qos = recorded_qos(bag)
    report = ReplayReport()
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        conns = [c for c in reader.connections if selected(c.topic, include, exclude or [], clock)]
        if not conns:
            return report
        pubs = {}
        for c in conns:
            if c.topic not in pubs:
                profile = qos.get(c.topic, QoSProfile(depth=16))
                pubs[c.topic] = node.create_publisher(message_class(c.msgtype), c.topic, profile)
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline:
            matched = [t for t, p in pubs.items()
                       if p.get_subscription_count() >= node.count_subscribers(t) > 0]
            waiting = [t for t, p in pubs.items()
                       if p.get_subscription_count() < node.count_subscribers(t)]
            if matched and not waiting:
                break
            time.sleep(0.02)
        report.unmatched = sorted(t for t, p in pubs.items() if p.get_subscription_count() == 0)
        t0 = reader.start_time + int(start * 1e9)
        t1 = reader.end_time if end is None else reader.start_time + int(end * 1e9)
        began = time.monotonic()
        while True:
            wall0 = time.monotonic()
            for con, stamp, raw in reader.messages(connections=conns, start=t0, stop=t1 + 1):
                due = wall0 + (stamp - t0) / 1e9 / rate
                now = time.monotonic()
                if due > now:
                    time.sleep(due - now)
                else:
                    report.max_late_s = max(report.max_late_s, now - due)
                if not rclpy.ok(context=node.context):
                    loop = False
                    break
                pubs[con.topic].publish(bytes(raw))
                report.sent[con.topic] = report.sent.get(con.topic, 0) + 1
            if not loop:
                break
            if log is not None:
                log(f"zo-replay: looping; {sum(report.sent.values())} messages so far")
        report.seconds = time.monotonic() - began
    return report


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    p = argparse.ArgumentParser(prog="zo-replay", description=__doc__.splitlines()[0])
    p.add_argument("bag", type=Path)
    p.add_argument("--rate", type=float, default=1.0, help="speed factor (2 = twice as fast)")
    p.add_argument("--start", type=float, default=0.0, help="seconds from the bag's start")
    p.add_argument("--end", type=float, default=None, help="seconds from the bag's start")
    p.add_argument("--topics", nargs="+", default=None, help="only these topics")
    p.add_argument("--exclude", nargs="+", default=[], help="not these topics")
    p.add_argument("--loop", action="store_true")
    p.add_argument("--clock", action="store_true", help="also publish the recorded /clock")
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
        rep = replay(node, args.bag, rate=args.rate, start=args.start, end=args.end,
                     include=args.topics, exclude=args.exclude, loop=args.loop,
                     clock=args.clock, wait=args.wait, log=print)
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
