"""The hub: owns the agents' states, runs the lockstep, simulates range sensors, records.

Iteration k: publish ``/clock`` = k·dt, then every agent's ``/agent_i/proximity`` and
``/agent_i/pose`` and ``/markers``; wait for every ``/agent_i/cmd_vel`` of k (or
``command_timeout`` seconds, then hold each silent agent in place and report it on
``/diagnostics``); integrate x_{k+1} = x_k + linear·dt; repeat. After the last iteration
it publishes the final poses, closes the bag and exits.

Iteration 0 starts only when every agent and the field have reported ``ready`` on
``/diagnostics`` (all their endpoints matched), each within the last
:data:`zo_msgs_py.status.SILENT_AFTER` seconds (a node gone silent since may be stuck,
:mod:`zo_field.launch.stall`), and the hub's own endpoints are matched. With a
``start_gate`` it then says ``ready`` in its status and waits for that file to exist too:
``zo-launch --settle`` makes it once the node processes have gone quiet, so that iteration 0
does not share the cores with DDS discovery, which goes on after every endpoint is matched
(:mod:`zo_field.launch.settle`).

With ``catch_up`` (``zo-launch --catch-up``, by default in runs of many processes)
iteration 0 has one more rule, for an agent whose participant hears nothing (a Fast DDS
fault, :mod:`zo_field.launch.stall`). An agent that has sent no command yet but is still
heard saying its start-up status (within :data:`ALIVE_WITHIN` s) is waited for beyond
``command_timeout``. After :data:`zo_msgs_py.status.UNFED_AFTER` seconds such an agent is
*unfed*: the hub says so on ``/diagnostics`` and in its status (``unfed``), the launcher
replaces its process by one that catches up on iteration 0's inputs, and the hub waits for
it up to :data:`zo_msgs_py.status.START_GRACE` seconds from iteration 0's start. So the
run stays whole: no agent is held.

Recording: every topic of the run goes into a rosbag2 MCAP bag (:mod:`zo_field.bag.recorder`).
Topics published by other nodes are recorded from raw subscriptions, as received; the
hub's own messages are recorded as the very CDR bytes it publishes.

Parameters:
    ``scenario`` (string, read-only): the scenario YAML.
    ``bag`` (string, read-only): bag folder to create (must not exist).
    ``iterations`` (int, read-only): overrides the scenario's count when > 0.
    ``command_timeout`` (double, s, > 0): how long to wait for the commands of one iteration.
    ``marker_every`` (int, ≥ 1): publish /markers every this many iterations.
    ``catch_up`` (bool, read-only): offer the agents' inputs transient local and wait for
    unfed agents in iteration 0 (below; ``zo-launch --catch-up``).
    ``progress_period`` (double, s, > 0): how often progress is reported.
    ``status_file`` (string, read-only): the run's status channel
    (:mod:`zo_msgs_py.status`: waiting, ready, started, progress, done, failed); empty:
    none.
    ``start_gate`` (string, read-only): a file whose existence iteration 0 also waits for
    (above); empty: none.
    ``max_step`` (double, read-only): largest accepted ‖u‖; 0 = the agents' own step cap
    step_fraction · (sensing_radius − r_safe).

The lockstep itself (who is waited for, who is held) is :class:`zo_field.ros.lockstep.Lockstep`.

Faults: an agent that misses ``command_timeout`` becomes *absent*: it is held
in place and the hub no longer waits for it, until any command of it arrives again (it
rejoins at the current iteration). Each change is a WARN status on ``/diagnostics`` (so in
the bag). A command that is not a TwistStamped of an iteration, not finite, or longer than
``max_step`` is refused and does not count as heard: the agent's valid command may still
come, and if none does within ``command_timeout`` the agent is held. Refusals are counted
(``refused`` on ``/diagnostics`` at most once a second, and in the bag's metadata). Once a
second the hub checks that each ``/agent_i/cmd_vel`` has one publisher and flags any other
on ``/diagnostics``. A field that sends no ground truth for
:data:`zo_msgs_py.status.FIELD_SILENT_AFTER` seconds while the current iteration waits
for it is said to be silent (WARN, and ``field_silent`` in the status: the launcher
restarts it), and said to answer again when it does; every agent is then waited for
again, the absent ones too.
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped, PoseArray, TwistStamped
from rcl_interfaces.msg import Log, ParameterDescriptor, ParameterEvent, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, Temperature
from visualization_msgs.msg import MarkerArray

from zo_agent.core.step import accepted_step
from zo_field.bag.provenance import run_provenance
from zo_field.bag.recorder import (
    EXIT_BAG_WRITE,
    SCENARIO_ATTACHMENT,
    BagWriteError,
    Recorder,
)
from zo_field.ros.live_view import LiveView
from zo_field.ros.lockstep import Lockstep
from zo_field.ros.lockstep import Refused as LockstepRefused
from zo_field.world.scenario import Scenario, ScenarioError, load
from zo_field.world.sensing import sensed_all
from zo_msgs_py import convert, qos, runtime, topics
from zo_msgs_py.qos import Qos
from zo_msgs_py.status import (
    FIELD_SILENT_AFTER,
    SILENT_AFTER,
    START_GRACE,
    UNFED_AFTER,
    StatusWriter,
)

#: The hub's timer (start, command timeouts, the end of the drain, progress): each callback
#: costs about 0.2 ms of CPU, so 10 Hz rather than the 50 Hz it had (timeouts are seconds).
TIMER_PERIOD = 0.1
#: Longest wait, after the last iteration, for messages still in flight.
DRAIN_TIMEOUT = 2.0
#: How often, before iteration 0, the hub logs whom it still waits for.
WAITING_PERIOD = 2.0
#: Seconds within which an agent counts as alive in iteration 0 from its start-up status,
#: which a node that has not started says every 0.2 s (``zo_msgs_py.runtime.Heartbeat``)
#: and stops saying once it has stepped.
ALIVE_WITHIN = 1.0


class HubNode(Node):
    """See the module docstring."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__(topics.HUB_NODE, **kwargs)  # type: ignore[arg-type]
        self._declare_parameters()
        self.scenario: Scenario = load(self.get_parameter("scenario").value)
        sc = self.scenario
        bag = self.get_parameter("bag").value
        if not bag:
            raise ValueError("parameter 'bag' (the bag folder to create) is required")
        want = int(self.get_parameter("iterations").value)
        self.iterations = want if want > 0 else sc.iterations
        self.n, self.d, self.dt = sc.n, sc.dimension, sc.dt
        self.dt_ns = convert.dt_nanoseconds(sc.dt)
        given = float(self.get_parameter("max_step").value)
        self.lockstep = Lockstep(sc.initial, self.iterations,
                                 given if given > 0 else accepted_step(sc.agent))
        self.finished = False
        #: After the last iteration: when the hub began waiting for the last telemetry,
        #: measurements and ground truth still in flight (at most DRAIN_TIMEOUT seconds).
        self.draining_since: float | None = None
        self.ready_nodes: set[str] = set()
        #: "every agent is absent" said (again once someone rejoins and all leave again).
        self.all_absent_said = False
        #: Each node's last status on /diagnostics before the run starts, and when it came
        #: (monotonic s).
        self.node_status: dict[str, str] = {}
        self.heard_at: dict[str, float] = {}
        #: Agents found unfed in iteration 0, waited for up to START_GRACE seconds.
        self.unfed: set[int] = set()
        #: The unfed agents still without a command as last said (``unfed``), and when.
        self.unfed_said: list[int] = []
        self.unfed_said_at = 0.0
        self.catch_up = bool(self.get_parameter("catch_up").value)
        gate = str(self.get_parameter("start_gate").value)
        #: The file iteration 0 waits for once every node is ready (None: no gate), and
        #: whether the hub has said it is ready.
        self.start_gate = Path(gate) if gate else None
        self.ready_said = False
        self.last_waiting = time.monotonic()
        self.expected = {topics.agent_node_fqn(i) for i in range(self.n)} | {
            "/" + topics.FIELD_NODE}
        self.x_star: np.ndarray | None = None
        #: The last iteration whose ground truth (``/field/minimiser``) the field sent,
        #: when the hub heard it (monotonic s), and whether the hub has said the field is
        #: silent (:meth:`check_field`) since.
        self.field_k = -1
        self.field_heard_at = 0.0
        self.field_silent_said = False
        #: When the hub sent the poses of each iteration the field has not answered yet
        #: (monotonic s): the field is silent only counting from the first of them.
        self.poses_sent_at: dict[int, float] = {}
        self.refusals = runtime.Refusals()
        #: Set when the bag could not be written (the run then ends).
        self.write_error: BagWriteError | None = None
        self.t_start = 0.0
        self.last_progress = 0.0
        self.status = StatusWriter(self.get_parameter("status_file").value)
        #: ``marker_every``, kept up to date by :meth:`on_set_parameters` (read once per
        #: iteration, where get_parameter cost about 5 µs).
        self.marker_every = int(self.get_parameter("marker_every").value)
        self.marker_codec = convert.MarkerEncoder(sc.n, list(sc.formation.edges()), sc.dimension,
                                                  self.dt_ns)

        #: How the run is made (stored in the bag's metadata at close).
        self.provenance = run_provenance()
        scenario_text = Path(self.get_parameter("scenario").value).read_bytes()
        self.recorder = Recorder(bag, attachments={SCENARIO_ATTACHMENT: scenario_text})
        port = int(self.get_parameter("foxglove_port").value)
        self.view: LiveView | None = None
        if port >= 0:
            self.view = LiveView(port, f"zo-formation {sc.name}")
            self.get_logger().info(f"live view: foxglove websocket on "
                                   f"ws://127.0.0.1:{self.view.port}")
        self.ready = runtime.Readiness()
        self.pub_topics: dict[object, str] = {}
        #: Recorded messages not yet written to the bag: (topic, CDR bytes, receive ns).
        self.unwritten: list[tuple[str, bytes, int]] = []
        self._create_endpoints()
        self.timer = self.create_timer(TIMER_PERIOD, self.on_timer)
        self.watch = runtime.PublisherWatch(self, [topics.command(i) for i in range(self.n)])
        self.graph_timer = self.create_timer(1.0, self.on_graph_check)

    def _declare_parameters(self) -> None:
        ro = ParameterDescriptor(read_only=True)
        self.declare_parameter("scenario", "", ro)
        self.declare_parameter("bag", "", ro)
        self.declare_parameter("iterations", 0, ro)
        self.declare_parameter("command_timeout", 5.0)
        self.declare_parameter("marker_every", 1)
        self.declare_parameter("catch_up", False, ParameterDescriptor(
            read_only=True, description="offer the agents' poses and range readings transient "
                                        "local and wait for an unfed agent in iteration 0 "
                                        "(zo-launch --catch-up)"))
        self.declare_parameter("progress_period", 1.0)
        self.declare_parameter("start_gate", "", ParameterDescriptor(
            read_only=True, description="a file whose existence iteration 0 also waits for, "
                                        "once every node is ready (zo-launch --settle; "
                                        "empty: none)"))
        self.declare_parameter("max_step", 0.0, ro)
        self.declare_parameter("status_file", "", ParameterDescriptor(
            read_only=True, description="JSON-lines status channel of the run (empty: none)"))
        self.declare_parameter("foxglove_port", -1, ParameterDescriptor(
            read_only=True, description="serve every topic over the Foxglove WebSocket "
                                        "protocol on this port of 127.0.0.1 (0: any free "
                                        "port, -1: off)"))
        self.add_on_set_parameters_callback(self.on_set_parameters)

    def _create_endpoints(self) -> None:
        """Publishers of the lockstep and raw, recorded subscriptions of everything else."""
        self.clock_pub = self._pub(Clock, topics.CLOCK, qos.CLOCK, 0)
        self.marker_pub = self._pub(MarkerArray, topics.MARKERS, qos.MARKERS, 0)
        self.diag_pub = self._pub(DiagnosticArray, topics.DIAGNOSTICS, qos.DIAGNOSTICS, 0)
        self.pose_pubs, self.prox_pubs = [], []
        inputs = qos.LOCKSTEP_INPUTS if self.catch_up else qos.LOCKSTEP
        nbs = self.scenario.formation.neighbours
        for i in range(self.n):
            self.pose_pubs.append(self._pub(PointStamped, topics.pose(i), inputs,
                                            2 + len(nbs[i])))  # field, agent i, neighbours
            self.prox_pubs.append(self._pub(PoseArray, topics.proximity(i), inputs, 1))
            self._raw(topics.command(i), TwistStamped, topics.COMMAND_TYPE,
                      lambda data, t, i=i: self.on_command(i, data, t))
            self._raw(topics.measurement(i), Temperature, topics.MEASUREMENT_TYPE,
                      offered=inputs)
            self._raw(topics.telemetry(i), JointState, topics.TELEMETRY_TYPE)
        self._raw(topics.FIELD_MINIMISER, PointStamped, topics.POSE_TYPE, self.on_minimiser)
        self._raw(topics.FIELD_MIN_VALUE, Temperature, topics.MEASUREMENT_TYPE)
        self._raw(topics.DIAGNOSTICS, DiagnosticArray, topics.DIAGNOSTICS_TYPE,
                  self.on_diagnostics, qos.DIAGNOSTICS, expect=0)
        # Every node's log and every parameter change (a run-time `ros2 param set`).
        self._raw(topics.ROSOUT, Log, topics.ROSOUT_TYPE, profile=qos.ROSOUT, expect=0)
        self._raw(topics.PARAMETER_EVENTS, ParameterEvent, topics.PARAMETER_EVENTS_TYPE,
                  profile=qos.PARAMETER_EVENTS, expect=0)

    # -- plumbing -----------------------------------------------------------------------

    def _pub(self, msg_type: type, topic: str, profile: Qos, expect: int):  # type: ignore[no-untyped-def]
        pub = self.create_publisher(msg_type, topic, profile.profile)
        self.pub_topics[pub] = topic
        self._register(topic, _type_name(msg_type), profile)
        if expect:
            self.ready.expect_subscribers(pub, expect)
        return pub

    def _raw(self, topic: str, msg_type: type, type_name: str, handler=None,  # type: ignore[no-untyped-def]
             profile: Qos = qos.LOCKSTEP, expect: int = 1, offered: Qos | None = None) -> None:
        """A raw subscription with ``profile`` whose messages are recorded, and handled by
        ``handler`` (data, receive time ns); ``offered``: the publisher's QoS, which the bag
        states, if it is not ``profile``."""
        self._register(topic, type_name, offered or profile)

        def on_raw(data: bytes, topic: str = topic) -> None:
            now = time.time_ns()
            self._record(topic, data, now)
            if handler is not None and not self.finished:
                handler(data, now)

        sub = self.create_subscription(msg_type, topic, on_raw, profile.profile, raw=True)
        if expect:
            self.ready.expect_publishers(sub, expect)

    def _register(self, topic: str, type_name: str, profile: Qos) -> None:
        self.recorder.add_topic(topic, type_name, profile)
        if self.view is not None:
            self.view.add_topic(topic, type_name)

    def _send(self, pub, data: bytes) -> None:  # type: ignore[no-untyped-def]
        """Publish CDR bytes and record the same bytes."""
        pub.publish(data)
        # The topic by publisher, not pub.topic_name: that asks rcl each time (about 1 µs).
        self._record(self.pub_topics[pub], data)

    def _record(self, topic: str, data: bytes, now: int | None = None) -> None:
        """Record a message (received at ``now``, default: now): it joins
        :attr:`unwritten`, which :meth:`write_recorded` writes to the bag."""
        if self.finished:
            return
        now = time.time_ns() if now is None else now
        self.unwritten.append((topic, data, now))
        if self.view is not None:
            self.view.log(topic, data, now)

    def write_recorded(self) -> None:
        """Write the recorded messages to the bag. Called once an iteration is published
        (its messages are on their way, and those received since the last call wait
        here), on every timer tick and before the bag is read or closed; the bag's own
        flush interval then bounds what a crash loses, as before."""
        if not self.unwritten or self.finished:
            return
        messages, self.unwritten = self.unwritten, []
        try:
            self.recorder.write_many(messages)
        except BagWriteError as exc:
            self.stop_recording(exc)

    def recorded(self) -> dict[str, int]:
        """Messages in the bag per topic, everything recorded so far included."""
        self.write_recorded()
        return self.recorder.counts()

    def stop_recording(self, exc: BagWriteError) -> None:
        """The bag cannot be written: end the run (exit status EXIT_BAG_WRITE); what was
        written stays a salvageable prefix of the bag."""
        self.finished = True
        self.write_error = exc
        text = f"{exc}; stopping the run at iteration {self.lockstep.k}"
        self.get_logger().error(text)
        self.status.write("failed", reason=text, k=self.lockstep.k)
        self.diag_pub.publish(runtime.status_array(self, text, DiagnosticStatus.ERROR,
                                                   {"event": "bag_write_error"}))

    def on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            if p.name in ("command_timeout", "progress_period"):
                if not isinstance(p.value, float) or not (math.isfinite(p.value) and p.value > 0):
                    return SetParametersResult(
                        successful=False, reason=f"{p.name} must be a number > 0, got {p.value!r}")
            if p.name == "marker_every" and (not isinstance(p.value, int) or p.value < 1):
                reason = f"marker_every must be an integer ≥ 1, got {p.value!r}"
                return SetParametersResult(successful=False, reason=reason)
        for p in params:
            if p.name == "marker_every":
                self.marker_every = p.value
        return SetParametersResult(successful=True)

    # -- callbacks -----------------------------------------------------------------------

    def on_diagnostics(self, data: bytes, _t: int) -> None:
        if self.lockstep.k > 0:  # heard until iteration 0 is done: who is unfed
            return
        arr = deserialize_message(data, DiagnosticArray)
        now = time.monotonic()
        for st in arr.status:
            if st.name in self.expected:
                self.node_status[st.name] = st.message
                self.heard_at[st.name] = now
                if st.message == runtime.READY:
                    self.ready_nodes.add(st.name)

    def silent(self, now: float) -> list[str]:
        """The nodes not heard within SILENT_AFTER seconds (never, or not lately): a
        node whose participant is stuck says nothing (:mod:`zo_field.launch.stall`)."""
        return sorted(n for n in self.expected
                      if now - self.heard_at.get(n, -math.inf) >= SILENT_AFTER)

    def waiting_for(self, now: float, silent: list[str]) -> str:
        """Who is not ready yet, and what each still misses (its last status); ``silent``:
        :meth:`silent` at ``now``."""
        parts = []
        for name in sorted((self.expected - self.ready_nodes) | set(silent)):
            last = self.node_status.get(name)
            if last is None:
                parts.append(f"{name} (no status heard)")
            elif name in silent:
                parts.append(f"{name} (silent for {now - self.heard_at[name]:.0f} s; last: "
                             f"{last})")
            else:
                parts.append(f"{name} ({last})")
        parts += [f"hub ({m})" for m in self.ready.missing()]
        if not parts and not self.gate_open():
            parts.append(f"the start gate {self.start_gate} (the launcher makes it once the "
                         "node processes are quiet: DDS discovery has settled)")
        return "; ".join(parts)

    def gate_open(self) -> bool:
        """Whether the start gate, if any, exists."""
        return self.start_gate is None or self.start_gate.exists()

    def on_minimiser(self, data: bytes, _t: int) -> None:
        try:
            k, self.x_star = convert.decode_point(data, self.d, self.dt_ns)
        except convert.ConversionError as exc:
            self.get_logger().warning(f"minimiser refused: {exc}")
            return
        self.field_k = max(self.field_k, k)
        self.field_heard_at = time.monotonic()
        for answered in [j for j in self.poses_sent_at if j <= self.field_k]:
            del self.poses_sent_at[answered]
        if self.field_silent_said:
            # The agents were absent for want of their readings, which come again: each is
            # waited for in this iteration, rather than held once more while its command,
            # which comes after the first agent's, is on its way.
            self.field_silent_said = self.all_absent_said = False
            self.lockstep.wait_for_all()
            self.report(DiagnosticStatus.WARN, f"iteration {self.lockstep.k}: the field "
                        "answers again; every agent is waited for again",
                        {"iteration": str(self.lockstep.k), "event": "field_back"})

    def on_command(self, i: int, data: bytes, _t: int) -> None:
        step = self.lockstep
        if step.k < 0 or self.finished or self.draining_since is not None:
            return
        try:
            k, u = convert.decode_command(data, self.d, self.dt, self.dt_ns)
            got = step.offer(i, k, u)
        except (convert.ConversionError, LockstepRefused) as exc:
            # Not heard: the agent's valid command may still come (a forged one must not
            # displace it); if none does, command_timeout holds the agent in place.
            self.refuse(f"command on {topics.command(i)}: {exc}")
            return
        if got.rejoined:
            self.all_absent_said = False
            self.report(DiagnosticStatus.WARN, f"agent {i} is back at iteration {step.k}",
                        {"iteration": str(step.k), "agent": str(i), "event": "rejoined"})
        if got.complete:
            self.advance()

    def refuse(self, text: str) -> None:
        """Count a refused message; its text goes to the log and, with the count, to
        /diagnostics at most once a second (a flood of bad messages is not a flood of
        statuses)."""
        self.refusals.add(text)
        self.get_logger().warning(f"refused {text}", throttle_duration_sec=5.0)

    def report_refusals(self) -> None:
        r = self.refusals
        if r.due():
            self.report(DiagnosticStatus.WARN,
                        f"refused {r.count} commands so far; last: {r.last}", r.values(),
                        log=False)

    def on_graph_check(self) -> None:
        self.report_refusals()
        for topic, text in self.watch.check():
            self.report(DiagnosticStatus.ERROR, text, {"topic": topic,
                                                       "event": "rogue_publisher"})

    def on_timer(self) -> None:
        if self.finished:
            return
        self.write_recorded()
        now = time.monotonic()
        if self.draining_since is not None:
            if self.drained() or now - self.draining_since > DRAIN_TIMEOUT:
                self.finish()
            return
        if self.lockstep.k < 0:
            self.maybe_start(now)
            return
        self.check_silent(now)
        self.check_field(now)
        if now - self.last_progress >= float(self.get_parameter("progress_period").value):
            self.progress(now)

    def alive_unheard(self, now: float) -> list[int]:
        """In iteration 0: the agents without a command that still say their start-up
        status (heard within ALIVE_WITHIN seconds)."""
        if self.lockstep.k != 0:
            return []
        return [i for i in self.lockstep.unheard()
                if now - self.heard_at.get(topics.agent_node_fqn(i), -math.inf) < ALIVE_WITHIN]

    def check_unfed(self, now: float) -> set[int]:
        """The agents waited for beyond ``command_timeout`` now: in iteration 0, the alive
        ones without a command, and those found unfed (said once, when they are found),
        until START_GRACE seconds from its start."""
        step = self.lockstep
        waited = now - step.sent_at
        if not self.catch_up or step.k != 0 or waited >= START_GRACE:
            return set()
        alive = self.alive_unheard(now)
        found = sorted(set(alive) - self.unfed) if waited >= UNFED_AFTER else []
        if found:
            self.unfed.update(found)
            self.report(DiagnosticStatus.WARN,
                        f"iteration 0: agents {found} sent no command within {waited:.1f} s but "
                        "still say their start-up status: most likely their participant hears "
                        f"nothing; waiting for them up to {START_GRACE:g} s (the launcher "
                        "replaces them)", {"iteration": "0", "agents": ",".join(map(str, found)),
                                           "event": "unfed"})
        # Said when the set changes, and again every UNFED_AFTER seconds while one of them
        # still lacks its command: the launcher replaces a replacement that stays unfed.
        lacking = [i for i in sorted(self.unfed) if not step.have[i]]
        if found or lacking != self.unfed_said or (
                lacking and now - self.unfed_said_at >= UNFED_AFTER):
            self.unfed_said, self.unfed_said_at = lacking, now
            self.status.write("unfed", nodes=[topics.agent_node_fqn(i) for i in lacking])
        return self.unfed.intersection(step.unheard()) | set(alive)

    def check_silent(self, now: float) -> None:
        """Hold the agents silent for ``command_timeout`` in this iteration (except those
        :meth:`check_unfed` still waits for), and go on once every agent is heard or held."""
        timeout = float(self.get_parameter("command_timeout").value)
        silent = self.lockstep.overdue(timeout, self.check_unfed(now))
        if silent is None:
            return
        if silent:
            self.report(DiagnosticStatus.WARN,
                        f"iteration {self.lockstep.k}: no command from agents {silent} within "
                        f"{timeout:g} s; held in place until they are heard again",
                        {"iteration": str(self.lockstep.k), "agents": ",".join(map(str, silent)),
                         "event": "absent"})
        # Every agent absent: nobody is waited for, yet each iteration still waits the
        # timeout (a chance to rejoin). Said once, not once per iteration.
        if len(self.lockstep.absent) == self.lockstep.n and not self.all_absent_said:
            self.all_absent_said = True
            self.report(DiagnosticStatus.WARN,
                        f"iteration {self.lockstep.k}: every agent is absent; each iteration "
                        f"now takes {timeout:g} s with all held until one is heard again",
                        {"iteration": str(self.lockstep.k), "event": "all_absent"})
        if self.lockstep.complete:
            self.advance()

    def check_field(self, now: float) -> None:
        """Say once (again after the field is heard anew) that the field has sent no
        ground truth of the current iteration, nor of any other, for
        :data:`FIELD_SILENT_AFTER` seconds since the hub sent the poses of the first
        iteration it has not answered: a WARN on ``/diagnostics`` and ``field_silent`` in
        the status, on which the launcher restarts the field's process (its participant is
        most likely stuck, :mod:`zo_field.launch.stall`). Meanwhile no agent has its
        reading, so every agent is held in every iteration.

        Counted from those poses, not from the field's last answer: an iteration 0 that
        waited up to :data:`zo_msgs_py.status.START_GRACE` seconds for an unfed agent
        (answered by the field at once) had the field taken for silent as soon as iteration
        1 began, and restarted (seen in CI, 2026-12-23)."""
        if self.field_silent_said or self.field_k >= self.lockstep.k:
            return
        asked = self.poses_sent_at.get(self.field_k + 1, self.t_start)
        quiet = now - max(self.field_heard_at, self.t_start, asked)
        if quiet < FIELD_SILENT_AFTER:
            return
        self.field_silent_said = True
        k = self.lockstep.k
        self.report(DiagnosticStatus.WARN,
                    f"iteration {k}: the field has not answered its poses (no ground truth "
                    f"for {quiet:.0f} s); no agent has its reading, so every agent is held "
                    "until the field answers again", {"iteration": str(k),
                                                      "event": "field_silent"})
        self.status.write("field_silent", k=k, seconds=round(quiet, 1))

    def maybe_start(self, now: float) -> None:
        """Start iteration 0 once every node and the hub's own endpoints are ready; until
        then say every WAITING_PERIOD whom the hub waits for."""
        silent = self.silent(now)
        if now - self.last_waiting >= WAITING_PERIOD:
            self.last_waiting = now
            waiting = self.waiting_for(now, silent)
            if waiting:
                self.get_logger().info(f"waiting for: {waiting}")
                self.status.write("waiting", waiting_for=waiting, silent=silent,
                                  unready=sorted(self.expected - self.ready_nodes))
        if self.ready_nodes >= self.expected and not silent and not self.ready.missing():
            if not self.gate_open():
                if not self.ready_said:  # the launcher's cue to watch the processes settle
                    self.ready_said = True
                    self.get_logger().info(f"all {len(self.expected)} nodes ready; iteration "
                                           f"0 waits for the start gate {self.start_gate}")
                    self.status.write("ready", nodes=len(self.expected))
                return
            self.t_start = now
            self.get_logger().info(f"all {len(self.expected)} nodes ready; iteration 0")
            self.publish_iteration(0)
            runtime.demote_event_threads()  # discovery is over
            self.status.write("started", nodes=len(self.expected))

    # -- the lockstep ---------------------------------------------------------------------

    def advance(self) -> None:
        nxt = self.lockstep.advance()
        if nxt >= self.iterations:
            self.draining_since = time.monotonic()  # every iteration is stepped
            self.report_refusals()  # the last count, recorded while the run drains
            self.publish_iteration(nxt, final=True)
        else:
            self.publish_iteration(nxt)

    def publish_iteration(self, k: int, final: bool = False) -> None:
        if k > self.field_k:
            self.poses_sent_at.setdefault(k, time.monotonic())
        self.publish_state(k, self.lockstep.x, final)
        self.lockstep.begin(k)

    def publish_state(self, k: int, x: np.ndarray, final: bool = False) -> None:
        """Every agent's pose and range reading, /clock and the markers, stamped k."""
        # Poses first: the field answers them, which is the next hop of the critical path;
        # the range readings, /clock and the markers follow while it does.
        for i in range(self.n):
            self._send(self.pose_pubs[i], convert.encode_point(x[i], k, self.dt_ns))
        if not final:
            sensed = sensed_all(x, self.scenario.agent.sensing_radius)
            for i in range(self.n):
                self._send(self.prox_pubs[i], convert.encode_proximity(sensed[i], k,
                                                                       self.dt_ns, i))
        self._send(self.clock_pub, convert.encode_clock(k, self.dt_ns))
        if final or k % self.marker_every == 0:
            self._send(self.marker_pub, self.marker_codec.encode(k, x, self.x_star))
        self.write_recorded()

    def report(self, level: bytes, message: str, values: dict[str, str],
               log: bool = True) -> None:
        if log:
            self.get_logger().warning(message)
        # Recorded by the raw /diagnostics subscription, like every other node's status.
        self.diag_pub.publish(runtime.status_array(self, message, level, values))

    def progress(self, now: float) -> None:
        self.last_progress = now
        k = self.lockstep.k
        if k < 0:
            return
        rate = k / max(now - self.t_start, 1e-9)
        err = (float(np.linalg.norm(self.positions().mean(axis=0) - self.x_star))
               if self.x_star is not None else None)
        self.status.write("progress", k=k, iterations=self.iterations, ips=round(rate, 2),
                          centroid_error=err, held=self.held())

    def drained(self) -> bool:
        """Whether the bag holds every agent's telemetry of the last iteration and the
        field's answer to the final poses."""
        counts = self.recorded()
        final = self.iterations + 1
        return (all(counts[topics.telemetry(i)] >= self.iterations for i in range(self.n))
                and all(counts[topics.measurement(i)] >= final for i in range(self.n))
                and counts[topics.FIELD_MINIMISER] >= final
                and counts[topics.FIELD_MIN_VALUE] >= final)

    def finish(self) -> None:
        self.progress(time.monotonic())
        self.write_recorded()
        if self.finished:  # the bag could not take them
            return
        elapsed = time.monotonic() - self.t_start
        try:
            self.recorder.close(self.bag_facts(self.iterations, seconds=f"{elapsed:.3f}"))
        except BagWriteError as exc:
            self.stop_recording(exc)
            return
        self.finished = True
        self.get_logger().info(f"done: {self.iterations} iterations in {elapsed:.3f} s, "
                               f"{self.held()} agent-iterations held; bag closed")
        stepped = (self.draining_since or time.monotonic()) - self.t_start
        self.status.write("done", k=self.iterations, seconds=round(elapsed, 3),
                          stepped_seconds=round(stepped, 3), held=self.held(),
                          refused=self.refused)

    @property
    def refused(self) -> int:
        return self.refusals.count

    def held(self) -> int:
        """Agent-iterations held in place so far."""
        return self.lockstep.held

    def positions(self) -> np.ndarray:
        """The agents' positions now, (n, d)."""
        return self.lockstep.x

    def bag_facts(self, iterations: int, **extra: str) -> dict[str, str]:
        """The bag's metadata ``custom_data``: counts, scenario, provenance."""
        return {"iterations": str(iterations), "held": str(self.held()),
                "refused": str(self.refused), **extra, "scenario": self.scenario.name,
                **self.provenance}

    def close(self) -> None:
        """Close the bag if the run was interrupted (SIGINT/SIGTERM), and the live view."""
        if self.view is not None:
            self.view.close()
            self.view = None
        self.write_recorded()
        if not self.finished:
            self.finished = True
            try:
                self.recorder.close(self.bag_facts(max(self.lockstep.k, 0),
                                                   interrupted="true"))
            except BagWriteError as exc:
                self.write_error = exc
        self.status.close()


def _type_name(msg_type: type) -> str:
    module = msg_type.__module__.split(".")[0]
    return f"{module}/msg/{msg_type.__name__}"


def main(args: list[str] | None = None, node_class: type[HubNode] = HubNode,
         prog: str = "zo-hub") -> int:
    """Run one hub node (``node_class``) in this process until its run ends."""
    hubs: list[HubNode] = []

    def close(nodes: list[Node]) -> None:
        for node in nodes:
            if isinstance(node, HubNode):
                node.close()

    def make() -> Iterator[HubNode]:
        hubs.append(node_class())
        yield hubs[-1]

    status = runtime.run(prog, sys.argv if args is None else args, make,
                         errors=(ScenarioError, ValueError),
                         done=lambda nodes: bool(nodes) and all(
                             isinstance(n, HubNode) and n.finished for n in nodes),
                         before_shutdown=close)
    failed = next((h.write_error for h in hubs if h.write_error is not None), None)
    if failed is not None:
        with contextlib.suppress(OSError):  # the log may sit on the full disk too
            print(f"{prog}: {failed}", file=sys.stderr, flush=True)
        return EXIT_BAG_WRITE
    return status


if __name__ == "__main__":
    sys.exit(main())
