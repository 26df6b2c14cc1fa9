"""Plumbing every node process shares: the executor, the spin loop, readiness heartbeats.

Executors (measured in this project's prototype): rclpy's
``EventsExecutor`` is about 3× faster than ``SingleThreadedExecutor`` here, but in this
build it can busy-loop and ignore SIGTERM when spun without a timeout while messages
cross processes, so :func:`spin` always spins with a finite timeout and re-checks
``rclpy.ok()`` and the caller's stop condition.

Readiness: a node is ready when each of its publishers and subscriptions has matched the
peers it expects (:meth:`Readiness.missing`). Until its first iteration it says so on
``/diagnostics`` (a ``DiagnosticArray`` whose status ``name`` is the node's fully
qualified name and ``message`` ``"ready"`` or ``"waiting: …"``); the hub starts iteration
0 when every node has said ``ready``.
"""

from __future__ import annotations

import contextlib
import faulthandler
import os
import signal
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy_impl
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from rclpy.task import Future
from rclpy.timer import Timer

from zo_msgs_py import environment

#: Raised by rcl calls made on an invalidated context (publishing after SIGTERM).
RCLError: type[Exception] = _rclpy_impl.RCLError
READY = "ready"
#: Spin timeout: how often the loop re-checks shutdown and the stop condition (a SIGINT
#: or the hub's end is seen within it). Each return costs the events executor about 0.2 ms
#: of CPU, so an idle node spinning with 0.05 s took 5.6 ms of CPU per second, with 0.25 s
#: 1.4 ms (``python -m bench.spin``): 63 processes (61 agents) had spent a seventh of the
#: two cores on it.
SPIN_TIMEOUT = 0.25
EXECUTORS = ("events", "single")


def make_executor(kind: str | None = None) -> Executor:
    """``events`` (default, env ``ZO_EXECUTOR``) or ``single``."""
    kind = kind or os.environ.get("ZO_EXECUTOR", "events")
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    if kind == "single":
        return SingleThreadedExecutor()
    raise ValueError(f"executor {kind!r} is not one of {EXECUTORS}")


def spin(executor: Executor, done: Callable[[], bool] = lambda: False) -> None:
    """Spin until shutdown or ``done()``, checked every :data:`SPIN_TIMEOUT` seconds.

    Each turn hands the executor :data:`SPIN_TIMEOUT` seconds at once
    (``spin_until_future_complete`` on a future that never completes) rather than one event
    (``spin_once``): the events executor then takes every message of those seconds in
    C++, without a return to this loop per message. Measured on one subscriber taking
    bursts of 15 messages: about 24 against 30 µs of CPU per message (``python -m
    bench.spin``, docs/benchmarks.md).
    """
    never = Future()
    try:
        while rclpy.ok(context=executor.context) and not done():
            try:
                executor.spin_until_future_complete(never, timeout_sec=SPIN_TIMEOUT)
            except RCLError:
                # A callback published after SIGINT/SIGTERM invalidated the context.
                if rclpy.ok(context=executor.context):
                    raise
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass


@dataclass
class Readiness:
    """Expected peer counts of a node's endpoints."""

    publishers: list[tuple[Publisher, int]] = field(default_factory=list)
    subscriptions: list[tuple[Subscription, int]] = field(default_factory=list)

    def expect_subscribers(self, pub: Publisher, count: int) -> None:
        self.publishers.append((pub, count))

    def expect_publishers(self, sub: Subscription, count: int) -> None:
        self.subscriptions.append((sub, count))

    def missing(self) -> list[str]:
        """Endpoints still short of their peers, as ``topic (have/need)``."""
        out = []
        for pub, need in self.publishers:
            have = pub.get_subscription_count()
            if have < need:
                out.append(f"{pub.topic_name} subscribers {have}/{need}")
        for sub, need in self.subscriptions:
            have = sub.get_publisher_count()
            if have < need:
                out.append(f"{sub.topic_name} publishers {have}/{need}")
        return out


#: A publisher endpoint without a node name may be the stale endpoint of a killed
#: process, which DDS keeps until its lease (about 20 s) expires: flag it only after this.
STALE_GRACE = 30.0
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"


class PublisherWatch:
    """Flags topics that have more publishers than the one that may write them.

    Call :meth:`check` periodically; it returns the newly flagged topics with a message
    naming the publishers. An extra publisher whose node is unknown (possibly the stale
    endpoint of a killed process), or of the same node as the others but in another
    participant (a restarted node's old and new process), is flagged only if it is still
    there after :data:`STALE_GRACE` seconds.
    """

    def __init__(self, node: Node, watched: list[str], expected: int = 1) -> None:
        self.node = node
        self.watched = watched
        self.expected = expected
        self.flagged: set[str] = set()
        self.unknown_since: dict[str, float] = {}

    def check(self) -> list[tuple[str, str]]:
        out = []
        now = time.monotonic()
        for topic in self.watched:
            # The count first: 9 µs a topic against 39 µs for the endpoints' details, which
            # are fetched only for a topic with too many publishers.
            infos = (self.node.get_publishers_info_by_topic(topic)
                     if self.node.count_publishers(topic) > self.expected else [])
            if len(infos) <= self.expected:
                self.flagged.discard(topic)
                self.unknown_since.pop(topic, None)
                continue
            if topic in self.flagged:
                continue
            names = sorted({f"{p.node_namespace.rstrip('/')}/{p.node_name}" for p in infos})
            known = [p for p in infos if p.node_name != UNKNOWN_NODE]
            # Beyond the stale endpoints of unknown nodes: one node's publishers, each in a
            # participant of its own (the first 12 bytes of the GUID), are the overlap of a
            # restarted node, whose new process the launcher starts before it stops the old.
            restarted = (len({(p.node_namespace, p.node_name) for p in known}) <= self.expected
                         and len({bytes(p.endpoint_gid[:12]) for p in known}) == len(known))
            if len(known) <= self.expected or restarted:
                first = self.unknown_since.setdefault(topic, now)
                if now - first < STALE_GRACE:
                    continue
            self.flagged.add(topic)
            out.append((topic, f"topic {topic} has {len(infos)} publishers, expected "
                               f"{self.expected}: {names}"))
        return out


def status_array(node: Node, message: str, level: bytes = DiagnosticStatus.OK,
                 values: dict[str, str] | None = None) -> DiagnosticArray:
    """One DiagnosticStatus from ``node`` wrapped in an array, stamped with the node clock."""
    arr = DiagnosticArray()
    arr.header.stamp = node.get_clock().now().to_msg()
    st = DiagnosticStatus()
    st.level = level
    st.name = node.get_fully_qualified_name()
    st.message = message
    st.hardware_id = str(os.getpid())
    st.values = [KeyValue(key=k, value=v) for k, v in (values or {}).items()]
    arr.status = [st]
    return arr


class Heartbeat:
    """A node's readiness on /diagnostics (``ready`` or ``waiting: …``, what the hub
    starts on) every ``period`` seconds until ``started()`` holds; logs once when ready.

    ``detail`` (optional) gives key/values for the status, such as what a ready node has
    heard so far: a node that stays ready and never starts says why in the bag.
    """

    def __init__(self, node: Node, ready: Readiness, diag_pub: Publisher,
                 started: Callable[[], bool], period: float = 0.2,
                 detail: Callable[[], dict[str, str]] | None = None) -> None:
        self.node, self.ready, self.diag_pub, self.started = node, ready, diag_pub, started
        self.detail = detail
        self.said_ready = False
        self.timer = steady_timer(node, period, self.beat)

    def beat(self) -> None:
        if self.started():
            self.timer.cancel()
            demote_event_threads()  # the run has begun: discovery is over
            return
        missing = self.ready.missing()
        msg = READY if not missing else "waiting: " + "; ".join(missing)
        if not missing and not self.said_ready:
            self.said_ready = True
            self.node.get_logger().info("ready: every endpoint matched its peers")
        values = self.detail() if self.detail is not None else None
        self.diag_pub.publish(status_array(self.node, msg, values=values))


#: Environment variable that injects a fault for the tests: a comma-separated list of
#: agent ids whose first process drops every input it receives, as a participant does
#: whose shared-memory port Fast DDS re-created under it (:mod:`zo_field.launch.stall`).
#: A replacement started with ``--catch-up`` hears again, and the launcher leaves every
#: ``ZO_FAULT_*`` variable out of a start of the whole system anew (``--start-attempts``).
#: Unset in every real run.
FAULT_DEAF = "ZO_FAULT_DEAF_AGENTS"
#: Likewise for the first replacement with ``--catch-up`` of the listed agents: it drops
#: every input too, so the launcher has to replace it once more, and leaves every
#: ``ZO_FAULT_*`` variable out of that one (:func:`zo_field.launch.stall.catch_up_again`).
FAULT_DEAF_CATCH_UP = "ZO_FAULT_DEAF_CATCH_UP"


def injected_deafness(agent_id: int, catch_up: bool = False) -> str | None:
    """The variable, :data:`FAULT_DEAF` (for a process with ``--catch-up``:
    :data:`FAULT_DEAF_CATCH_UP`), if it names ``agent_id``, else None.

    Raises:
        ValueError: If the variable is set to something that is not a list of ids.
    """
    var = FAULT_DEAF_CATCH_UP if catch_up else FAULT_DEAF
    text = os.environ.get(var, "")
    try:
        ids = {int(s) for s in text.split(",") if s.strip()}
    except ValueError:
        raise ValueError(f"{var} must be comma-separated agent ids, got {text!r}") from None
    return var if agent_id in ids else None


def steady_timer(node: Node, period: float, callback: Callable[[], None]) -> Timer:
    """A timer on the steady clock: it fires even while sim time (use_sim_time and no
    /clock yet) stands still, which a timer on the node's ROS clock would not."""
    return node.create_timer(period, callback, clock=RosClock(clock_type=ClockType.STEADY_TIME))


#: The signal on which a node process writes every thread's Python stack to its log
#: (:func:`enable_stack_dumps`): what the launcher sends a node that misses its start-up
#: (:mod:`zo_field.launch.stacks`). SIGUSR1's default action would end the process, so the
#: launcher sends it only to a process that catches it.
STACK_SIGNAL = signal.SIGUSR1


def enable_stack_dumps() -> None:
    """Write every thread's Python stack to stderr (the node's log) on :data:`STACK_SIGNAL`.

    :mod:`faulthandler` writes it from the signal handler itself, without the GIL, so it
    also shows a main thread blocked inside rclpy's C code (a participant stuck in Fast
    DDS), which a handler written in Python would never run for."""
    faulthandler.register(STACK_SIGNAL, file=sys.stderr, all_threads=True)


def run(prog: str, args: list[str] | None, make_nodes: Callable[[], Iterator[Node]], *,
        errors: tuple[type[Exception], ...] = (ValueError,),
        done: Callable[[list[Node]], bool] | None = None,
        before_shutdown: Callable[[list[Node]], None] | None = None) -> int:
    """A node process's whole life: init, create the nodes, spin, clean up.

    Args:
        prog: Name for error messages.
        args: Command line (with ``--ros-args``).
        make_nodes: Yields the nodes to host; one of ``errors`` while creating them (a bad
            parameter or scenario) exits with status 2 and a message.
        done: Stops spinning when it returns True (the hub, after its last iteration).
        before_shutdown: Runs before the nodes are destroyed (the hub closes its bag).

    Returns:
        The exit status.
    """
    # SIGINT and SIGTERM only set a flag, checked between two spins: no KeyboardInterrupt
    # raised inside a callback (rclpy logs that as FATAL) and no context invalidated while
    # a callback still publishes. rclpy's own handlers are therefore not installed.
    stop = StopSignals()
    enable_stack_dumps()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    executor = make_executor()
    nodes: list[Node] = []
    why = "error"
    try:
        try:
            for node in make_nodes():
                nodes.append(node)
                executor.add_node(node)
                node.get_logger().info(f"started (pid {os.getpid()})")
        except errors as exc:
            print(f"{prog}: {exc}", file=sys.stderr)
            return 2
        finished = (lambda: done(nodes)) if done is not None else (lambda: False)
        spin(executor, lambda: stop.received is not None or finished())
        why = f"on {stop.received}" if stop.received else "the run is over"
        if stop.received:
            drain(executor)
    finally:
        if before_shutdown is not None:
            before_shutdown(nodes)
        for node in nodes:
            with contextlib.suppress(Exception):
                node.get_logger().info(f"stopping: {why}")
        shutdown(executor, nodes)
        stop.restore()
    return 0


#: Fast DDS names its timed-events thread ``dds.ev.<participant>`` (Fast DDS 2.14).
EVENT_THREAD_PREFIX = "dds.ev."
#: ``ZO_EVENT_THREADS=keep`` leaves the event threads as they are (the benchmark compares;
#: the launcher sets it for runs of many processes, :mod:`zo_field.launch.children`).
EVENT_THREADS_VAR = environment.EVENT_THREADS_VAR


def demote_event_threads() -> list[int]:
    """Under ``SCHED_BATCH``, put this process's Fast DDS event threads under ``SCHED_IDLE``.

    The event thread runs the middleware's timers. A reliable writer restarts a timer
    (nack suppression) for each reader of each sample it writes, and each restart wakes
    that thread; woken on the publisher's core while the other is busy, it takes the core
    from the publisher, then wakes again when the publisher releases the writer's lock
    (``perf record -e sched:sched_wakeup`` of a default run: 1063 wake-ups a second from
    the field's main thread). Under ``SCHED_IDLE`` it runs when a core has nothing else to
    do and never preempts on wake-up. Its timers (heartbeats, repairs, participant
    announcements every few seconds) are not on the lockstep's path, and a lockstep
    always leaves a core idle soon, since every node waits for the others once per
    iteration. Measured when every node ran in a session (and autogroup) of its own: the
    default run 14 % faster (median of 6 alternating rounds); per iteration the hub's main
    thread preempted 1.7 times instead of 9.2, the field's 1.2 instead of 5.6
    (``/proc/<pid>/task/*/status``, a run of each). With the nodes in the launcher's
    session (:mod:`zo_field.launch.children`) most of that preemption is gone either way,
    and the gain is small: 0.98 and 1.08 round by round in the bench of 2026-12-18.

    Only under ``SCHED_BATCH``, the lockstep's policy (:mod:`zo_field.launch.children`):
    in real time, or in a process started by hand, the threads keep the policy they have.
    Only once the run has begun (a node's :class:`Heartbeat` ends, the hub publishes
    iteration 0): during discovery the same thread runs the timers of discovery's own
    reliable endpoints. 61 agents as 63 forked processes with a discovery server started
    in 17.8, 21.3 and 18.6 s with the threads demoted from the start, against 14.1, 15.1
    and 16.0 s demoted once the run had begun.

    With ``ZO_EVENT_THREADS=keep`` in the environment it does nothing (``python -m bench``
    runs the lockstep both ways).

    Returns:
        The thread ids demoted (none if the process is not under ``SCHED_BATCH``).
    """
    if (not hasattr(os, "SCHED_IDLE") or os.sched_getscheduler(0) != os.SCHED_BATCH
            or os.environ.get(EVENT_THREADS_VAR) == "keep"):
        return []
    demoted = []
    for task in Path("/proc/self/task").iterdir():
        try:
            if not (task / "comm").read_text().startswith(EVENT_THREAD_PREFIX):
                continue
            os.sched_setscheduler(int(task.name), os.SCHED_IDLE, os.sched_param(0))
        except (OSError, ValueError):
            continue  # the thread ended meanwhile
        demoted.append(int(task.name))
    return demoted


@dataclass
class Refusals:
    """A node's refused messages: how many, the last reason, and whether a count is still to
    be reported (:meth:`due`, called once a second, so a flood of bad messages is not a
    flood of statuses)."""

    count: int = 0
    last: str = ""
    reported: int = 0

    def add(self, reason: str) -> None:
        self.count += 1
        self.last = reason

    def due(self) -> bool:
        """Whether there are refusals since the last report (and mark them reported)."""
        if self.count <= self.reported:
            return False
        self.reported = self.count
        return True

    def values(self) -> dict[str, str]:
        """The /diagnostics key-values of a report."""
        return {"refused": str(self.count), "event": "refused"}


#: After a stop signal, how long the callbacks of messages already delivered may still run
#: (the hub records them before it closes its bag).
DRAIN_SECONDS = 0.2


def drain(executor: Executor) -> None:
    """Run the callbacks of what has already arrived, for at most :data:`DRAIN_SECONDS`."""
    deadline = time.monotonic() + DRAIN_SECONDS
    with contextlib.suppress(Exception):
        while time.monotonic() < deadline and rclpy.ok(context=executor.context):
            executor.spin_once(timeout_sec=0.02)


class StopSignals:
    """SIGINT and SIGTERM as a flag (:attr:`received`, the signal's name) for a spin loop."""

    def __init__(self) -> None:
        self.received: str | None = None
        self._old = {sig: signal.signal(sig, self._on) for sig in (signal.SIGINT,
                                                                     signal.SIGTERM)}

    def _on(self, signum: int, _frame: object) -> None:
        self.received = signal.Signals(signum).name

    def restore(self) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)


def shutdown(executor: Executor, nodes: list[Node]) -> None:
    """Destroy nodes and shut the context down; never raises (runs in ``finally``)."""
    for node in nodes:
        try:
            executor.remove_node(node)
            node.destroy_node()
        except Exception:
            pass
    try:
        executor.shutdown(timeout_sec=1.0)
    except Exception:
        pass
    rclpy.try_shutdown(context=executor.context)
