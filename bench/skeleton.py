"""The lockstep's graph with nothing but the messages: an upper bound on its rate.

``python -m bench.skeleton ROLE ITERATIONS [--clock-subscribers] [--essential]`` (and for
the hub ``[--times FILE] [--go FILE]``, :mod:`bench.interleave`'s) with ROLE ``hub``,
``field`` or ``agent_I``: nine processes (for the default scenario) with the system's
topics, message types, QoS, executor and raw codecs (:mod:`zo_msgs_py.convert`), so exactly
the deliveries of a real iteration, 7n + 4|E| + 2, but callbacks that only count: no
estimate, no formation term, no integration, no recording, no checks
(``--clock-subscribers``: the field and the agents also subscribe ``/clock`` through
``use_sim_time``, as the system did before, 8n + 4|E| + 3; ``--essential``: the nodes do
the part of the product's work that no implementation of this design can leave out, and
nothing else: the hub records every message of the run in a bag with the product's
recorder, the field evaluates f_k through the scenario's sensors at each pose, and each
agent computes its step (``agent_step``, with certification) on the inputs of the
scenario's first iteration; so its rate bounds what the real lockstep can reach). The hub
publishes every pose,
range reading and ``/clock`` of iteration k, the field answers each pose with its
measurement (and the ground truth once per iteration), each agent sends its telemetry and
command once it has all its inputs of k, and the hub starts k + 1 when it has every
command. After ITERATIONS the hub prints ``SKELETON iterations=K seconds=S cpu_s=C`` (C:
its CPU over those S seconds) and exits; the bench ends the others (SIGINT), and each
prints ``SKELETON iterations=K cpu_s=C``: the iterations it answered and its CPU from its
first input to its last answer. Nodes say ``ready`` on ``/skeleton/ready`` once their
endpoints are matched, and the hub starts when all have.
"""

from __future__ import annotations

import functools
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import PointStamped, PoseArray, TwistStamped
from rclpy.context import Context
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, Temperature
from std_msgs.msg import String

from zo_agent.core import scalar
from zo_agent.core.step import AgentParams, agent_step
from zo_field.bag.recorder import Recorder
from zo_field.world import scenario
from zo_field.world.sensing import Sensors, sensed_relative
from zo_msgs_py import convert, qos, runtime, topics

READY = "/skeleton/ready"


class _Skeleton(Node):
    """Plumbing of every role: raw lockstep endpoints, counted by a Readiness."""

    def __init__(self, role: str, sc: scenario.Scenario, sim_time: bool = False,
                 context: Context | None = None, essential: bool = False) -> None:
        super().__init__(f"skeleton_{role}", context=context,
                         parameter_overrides=[Parameter("use_sim_time", value=sim_time)])
        self.role, self.sc, self.essential = role, sc, essential
        self.d, self.dt_ns = sc.dimension, convert.dt_nanoseconds(sc.dt)
        self.x = np.zeros(sc.dimension)  # every position and vector sent: no computation
        self.ready = runtime.Readiness()

    def sub(self, msg_type: type, topic: str, callback: Callable[[bytes], None]) -> None:
        s = self.create_subscription(msg_type, topic, callback, qos.LOCKSTEP.profile, raw=True)
        self.ready.expect_publishers(s, 1)

    def pub(self, msg_type: type, topic: str, expect: int) -> Publisher:
        p = self.create_publisher(msg_type, topic, qos.LOCKSTEP.profile)
        self.ready.expect_subscribers(p, expect)
        return p


class _Hub(_Skeleton):
    """Publishes iteration k; starts k + 1 once it has every command of k."""

    def __init__(self, sc: scenario.Scenario, iterations: int,
                 context: Context | None = None, essential: bool = False,
                 go: Path | None = None) -> None:
        #: With ``go``: the file whose existence starts iteration 0 (once all are ready).
        self.go = go
        #: With ``essential``: the bag every message goes to, and those not written yet.
        self.bag: tempfile.TemporaryDirectory[str] | None = None
        self.recorder: Recorder | None = None
        self.unwritten: list[tuple[str, bytes, int]] = []
        if essential:
            self.bag = tempfile.TemporaryDirectory(prefix="bench_skeleton_")
            self.recorder = Recorder(Path(self.bag.name) / "bag")
        super().__init__("hub", sc, context=context, essential=essential)
        n, nbs = sc.n, sc.formation.neighbours
        self.iterations = iterations
        self.poses = [self.pub(PointStamped, topics.pose(i), 2 + len(nbs[i])) for i in range(n)]
        self.proxs = [self.pub(PoseArray, topics.proximity(i), 1) for i in range(n)]
        self.clock = self.create_publisher(Clock, topics.CLOCK, qos.CLOCK.profile)
        if self.recorder is not None:
            for p in self.poses:
                self.recorder.add_topic(p.topic_name, topics.POSE_TYPE, qos.LOCKSTEP)
            for p in self.proxs:
                self.recorder.add_topic(p.topic_name, topics.PROXIMITY_TYPE, qos.LOCKSTEP)
            self.recorder.add_topic(topics.CLOCK, topics.CLOCK_TYPE, qos.CLOCK)
        self.rel = np.zeros((len(nbs[0]), self.d))  # a range reading of the centre's size
        self.have = [False] * n
        self.k = -1
        self.seen: set[str] = set()
        self.done = False
        self.t0 = self.cpu0 = self.seconds = self.cpu = 0.0
        #: The wall-clock time (``time.time()``) each iteration began: ``--times``' file.
        self.started: list[float] = []
        for i in range(n):
            self.sub(TwistStamped, topics.command(i), functools.partial(self.on_command, i))
            self.sub(Temperature, topics.measurement(i), self.ignore)  # the recorder's
            self.sub(JointState, topics.telemetry(i), self.ignore)
        self.sub(PointStamped, topics.FIELD_MINIMISER, self.ignore)
        self.sub(Temperature, topics.FIELD_MIN_VALUE, self.ignore)
        self.create_subscription(String, READY, self.on_ready, 64)

    def ignore(self, _raw: bytes) -> None:
        pass

    def on_ready(self, msg: String) -> None:
        self.seen.add(msg.data)

    def publish(self, k: int) -> None:
        self.k = k
        self.started.append(time.time())
        self.have = [False] * len(self.have)
        sent = [(p, convert.encode_point(self.x, k, self.dt_ns)) for p in self.poses]
        sent += [(p, convert.encode_proximity(self.rel, k, self.dt_ns, i))
                 for i, p in enumerate(self.proxs)]
        sent.append((self.clock, convert.encode_clock(k, self.dt_ns)))
        for p, data in sent:
            p.publish(data)
        if self.recorder is not None:  # as the hub: its own messages, then one write
            self.unwritten += [(p.topic_name, data, time.time_ns()) for p, data in sent]
            self.recorder.write_many(self.unwritten)
            self.unwritten = []

    def sub(self, msg_type: type, topic: str, callback: Callable[[bytes], None]) -> None:
        if self.recorder is None:
            return super().sub(msg_type, topic, callback)
        self.recorder.add_topic(topic, f"{msg_type.__module__.split('.')[0]}/msg/"
                                       f"{msg_type.__name__}", qos.LOCKSTEP)

        def recorded(raw: bytes) -> None:
            self.unwritten.append((topic, raw, time.time_ns()))
            callback(raw)

        return super().sub(msg_type, topic, recorded)

    def on_command(self, i: int, raw: bytes) -> None:
        k, _ = convert.decode_command(raw, self.d, self.sc.dt, self.dt_ns)
        if k != self.k or self.have[i]:
            return
        self.have[i] = True
        if not all(self.have):
            return
        if k + 1 < self.iterations:
            self.publish(k + 1)
            return
        self.done = True
        self.seconds = time.monotonic() - self.t0
        self.cpu = time.process_time() - self.cpu0
        if self.recorder is not None and self.bag is not None:
            self.recorder.close()
            self.bag.cleanup()

    def run(self, executor: Executor) -> int:
        """Wait for every node (and, with :attr:`go`, for that file to exist), then run."""
        others = {"field", *(f"agent_{i}" for i in range(self.sc.n))}
        deadline = time.monotonic() + 60
        while (self.ready.missing() or self.seen < others) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        if self.ready.missing() or self.seen < others:
            print(f"bench_skeleton: not ready: {self.ready.missing()}, heard "
                  f"{sorted(self.seen)}", file=sys.stderr)
            return 1
        while self.go is not None and not self.go.exists():
            executor.spin_once(timeout_sec=0.01)
        self.t0, self.cpu0 = time.monotonic(), time.process_time()
        self.publish(0)
        runtime.demote_event_threads()  # as the system's hub does
        runtime.spin(executor, done=lambda: self.done)
        print(f"SKELETON iterations={self.iterations} seconds={self.seconds:.3f} "
              f"cpu_s={self.cpu:.3f}", flush=True)
        return 0


class _Answerer(_Skeleton):
    """The field or an agent: says ``ready`` until its first input, and counts its CPU
    from the first input to the last answer."""

    def __init__(self, role: str, sc: scenario.Scenario, sim_time: bool = False,
                 context: Context | None = None, essential: bool = False) -> None:
        super().__init__(role, sc, sim_time, context, essential)
        self.announce = self.create_publisher(String, READY, 64)
        self.started = False
        self.cpu_first = self.cpu_last = 0.0
        self.answers = 0
        self.heartbeat = runtime.steady_timer(self, 0.2, self.on_heartbeat)

    def on_heartbeat(self) -> None:
        if self.started:
            self.heartbeat.cancel()
            runtime.demote_event_threads()  # as the system's nodes do once they start
        elif not self.ready.missing():
            self.announce.publish(String(data=self.role))

    def heard(self) -> None:
        if not self.started:
            self.started, self.cpu_first = True, time.process_time()

    def answered(self) -> None:
        self.cpu_last = time.process_time()
        self.answers += 1

    def run(self, executor: Executor) -> int:
        runtime.spin(executor)
        print(f"SKELETON iterations={self.answers} cpu_s={self.cpu_last - self.cpu_first:.3f}",
              flush=True)
        return 0


class _Field(_Answerer):
    """Answers each pose with its measurement, and the ground truth once per iteration."""

    def __init__(self, sc: scenario.Scenario, sim_time: bool = False,
                 context: Context | None = None, essential: bool = False) -> None:
        super().__init__("field", sc, sim_time, context, essential)
        self.sensors = Sensors(sc.sensors, sc.seed, sc.n)
        self.x0 = np.array(sc.initial, dtype=np.float64)
        nbs = sc.formation.neighbours
        self.meas = [self.pub(Temperature, topics.measurement(i), 2 + len(nbs[i]))
                     for i in range(sc.n)]
        self.minimiser = self.pub(PointStamped, topics.FIELD_MINIMISER, 1)
        self.min_value = self.pub(Temperature, topics.FIELD_MIN_VALUE, 1)
        self.announced = -1
        for i in range(sc.n):
            self.sub(PointStamped, topics.pose(i), functools.partial(self.on_pose, i))

    def on_pose(self, i: int, raw: bytes) -> None:
        self.heard()
        k, _ = convert.decode_point(raw, self.d, self.dt_ns)
        y = 0.0
        if self.essential:  # f_k at agent i's first position: the same work as anywhere
            y = self.sensors.read(i, k, float(self.sc.field.value(self.x0[i], k)[0]))
        self.meas[i].publish(convert.encode_scalar(y, k, self.dt_ns))
        if k > self.announced:
            self.announced = k
            self.minimiser.publish(convert.encode_point(self.x, k, self.dt_ns))
            self.min_value.publish(convert.encode_scalar(0.0, k, self.dt_ns))
            self.answered()


class _Agent(_Answerer):
    """Sends telemetry and command of k once it has all its inputs of k."""

    def __init__(self, sc: scenario.Scenario, i: int, sim_time: bool = False,
                 context: Context | None = None, essential: bool = False) -> None:
        super().__init__(f"agent_{i}", sc, sim_time, context, essential)
        self.i = i
        if essential:  # the inputs of iteration 0, for the step
            scalar.warm_up()
            x0 = np.array(sc.initial, dtype=np.float64)
            y0 = sc.field.value(x0, 0)
            nb = list(sc.formation.neighbours[i])
            self.step_inputs = (x0[i], float(y0[i]), x0[nb], y0[nb],
                                sc.formation.displacements(i),
                                sensed_relative(x0, i, sc.agent.sensing_radius),
                                AgentParams.from_values(sc.agent.values()))
        self.cmd = self.pub(TwistStamped, topics.command(i), 1)
        self.tel = self.pub(JointState, topics.telemetry(i), 1)
        nbs = sc.formation.neighbours[i]
        self.need = 2 * (1 + len(nbs)) + 1  # poses, measurements, the range reading
        self.count: defaultdict[int, int] = defaultdict(int)
        self.values = dict.fromkeys(topics.TELEMETRY_SCALARS, 0.0)
        for j in (i, *nbs):
            self.sub(PointStamped, topics.pose(j), self.on_pose)
            self.sub(Temperature, topics.measurement(j), self.on_measurement)
        self.sub(PoseArray, topics.proximity(i), self.on_proximity)

    def on_pose(self, raw: bytes) -> None:
        self.on_input(convert.decode_point(raw, self.d, self.dt_ns)[0])

    def on_measurement(self, raw: bytes) -> None:
        self.on_input(convert.decode_scalar(raw, self.dt_ns)[0])

    def on_proximity(self, raw: bytes) -> None:
        self.on_input(convert.decode_proximity(raw, self.d, self.dt_ns)[0])

    def on_input(self, k: int) -> None:
        self.heard()
        self.count[k] += 1
        if self.count[k] < self.need:
            return
        del self.count[k]
        if self.essential:
            agent_step(*self.step_inputs)
        self.tel.publish(convert.encode_telemetry(self.values, self.x, self.x, k, self.dt_ns,
                                                  self.i))
        self.cmd.publish(convert.encode_command(self.x, k, self.sc.dt, self.dt_ns))
        self.answered()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    clock_subscribers = "--clock-subscribers" in argv
    essential = "--essential" in argv
    argv = [a for a in argv if a not in ("--clock-subscribers", "--essential")]
    # The hub's --times FILE: it writes each iteration's start (time.time()) there, a line
    # each; --go FILE: it starts iteration 0 once that file exists (bench.interleave).
    files: dict[str, Path] = {}
    for option in ("--times", "--go"):
        if option in argv:
            at = argv.index(option)
            if at + 1 >= len(argv):
                print(f"bench_skeleton: {option} needs a file", file=sys.stderr)
                return 2
            files[option] = Path(argv[at + 1])
            del argv[at:at + 2]
    times = files.get("--times")
    role, iterations = argv[1], int(argv[2])
    sc = scenario.load(scenario.builtin("default"))
    agent = role[6:] if role.startswith("agent_") else ""
    if not (role in ("hub", "field") or (agent.isdigit() and int(agent) < sc.n)):
        print(f"bench_skeleton: role must be hub, field or agent_0 … agent_{sc.n - 1}, got "
              f"{role!r}", file=sys.stderr)
        return 2
    rclpy.init(args=argv)
    executor = runtime.make_executor()
    node: _Hub | _Answerer = (
        _Hub(sc, iterations, essential=essential, go=files.get("--go")) if role == "hub" else
        _Field(sc, clock_subscribers, essential=essential) if role == "field" else
        _Agent(sc, int(agent), clock_subscribers, essential=essential))
    executor.add_node(node)
    try:
        return node.run(executor)
    finally:
        if times is not None and isinstance(node, _Hub):
            times.write_text("".join(f"{t:.6f}\n" for t in node.started))
        runtime.shutdown(executor, [node])


if __name__ == "__main__":
    sys.exit(main())
