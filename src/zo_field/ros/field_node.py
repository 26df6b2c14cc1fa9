"""The field node: owns the drifting f_k and answers each agent's measurement.

Topics:
    subscribes ``/agent_i/pose`` (PointStamped) for every agent i;
    publishes ``/agent_i/measurement`` (Temperature: f_k(x_i), stamped like the pose, with
    the scenario's sensor noise, dropout and faults, :class:`zo_field.world.sensing.Sensors`;
    a lost or faulty reading is sent as "no reading": temperature NaN, variance +inf),
    ``/field/minimiser`` (PointStamped x*_k) and ``/field/min_value`` (Temperature f*_k)
    once per iteration, after its last measurement (or with the first pose of a later
    iteration if one of k's never came), and readiness on ``/diagnostics``.

Parameters:
    ``scenario`` (string, read-only): path of the scenario YAML (field, formation, dt).
    ``use_sim_time`` (bool): false (set by the launcher): the node's time is its poses'
    stamps, so it does not subscribe ``/clock``.

A pose that is not valid gets no measurement and does not count as answered, so a forged
one cannot displace the hub's: bytes that are not a PointStamped, a stamp that is not an
iteration or lies beyond the run (parameter ``iterations``, K; the hub's last poses are
those of K), a position that is not finite or beyond ``MAX_COORDINATE``, z ≠ 0 in 2-D. Each
is counted and logged, and the count goes to ``/diagnostics`` at most once a second (key
``refused``). Each agent's valid pose is answered once per iteration (first wins:
duplicates and older iterations are ignored). Once a second the node checks that each
``/agent_i/pose`` has exactly one publisher (the hub) and flags any other.
"""

from __future__ import annotations

import functools
import math
import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import Temperature

from zo_field.world.scenario import Scenario, ScenarioError, load
from zo_field.world.sensing import Sensors
from zo_msgs_py import convert, qos, runtime, topics


class FieldNode(Node):
    """See the module docstring."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__(topics.FIELD_NODE, **kwargs)  # type: ignore[arg-type]
        self.declare_parameter("scenario", "", ParameterDescriptor(
            description="scenario YAML path", read_only=True))
        self.declare_parameter("iterations", 0, ParameterDescriptor(
            description="the run's iteration count K (0: the scenario's)", read_only=True))
        self.declare_parameter("catch_up", False, ParameterDescriptor(
            description="offer the measurements transient local (zo-launch --catch-up)",
            read_only=True))
        path = self.get_parameter("scenario").value
        self.scenario: Scenario = load(path)
        sc = self.scenario
        self.dt_ns = convert.dt_nanoseconds(sc.dt)
        #: The ground truth's last iteration sent, the latest iteration with a pose, and
        #: how many agents' poses of it were answered.
        self.announced = self.current = -1
        self.answered_now = 0
        self.started = False
        self.k_max = int(self.get_parameter("iterations").value) or sc.iterations
        self.refusals = runtime.Refusals()
        self.answered = [-1] * sc.n
        self.pose_names = [f"pose of agent {i}" for i in range(sc.n)]  # for refusals
        #: The readings: f_k at each pose, with the scenario's noise, dropout and faults.
        self.sensors = Sensors(sc.sensors, sc.seed, sc.n)
        self.meas_pubs = []
        # Transient local with catch_up: a replacement agent gets iteration 0 (qos).
        inputs = (qos.LOCKSTEP_INPUTS if self.get_parameter("catch_up").value
                  else qos.LOCKSTEP).profile
        self.ready = runtime.Readiness()
        for i in range(sc.n):
            pub = self.create_publisher(Temperature, topics.measurement(i), inputs)
            # agent i, its neighbours, and the hub's recorder
            self.ready.expect_subscribers(pub, 2 + len(sc.formation.neighbours[i]))
            self.meas_pubs.append(pub)
            sub = self.create_subscription(PointStamped, topics.pose(i),
                                           functools.partial(self.on_pose, i),
                                           qos.LOCKSTEP.profile, raw=True)
            self.ready.expect_publishers(sub, 1)
        lockstep = qos.LOCKSTEP.profile
        self.min_pub = self.create_publisher(PointStamped, topics.FIELD_MINIMISER, lockstep)
        self.val_pub = self.create_publisher(Temperature, topics.FIELD_MIN_VALUE, lockstep)
        self.ready.expect_subscribers(self.min_pub, 1)
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                              qos.DIAGNOSTICS.profile)
        self.heartbeat = runtime.Heartbeat(self, self.ready, self.diag_pub,
                                           lambda: self.started)
        self.watch = runtime.PublisherWatch(self, [topics.pose(i) for i in range(sc.n)])
        self.graph_timer = runtime.steady_timer(self, 1.0, self.on_graph_check)
        self.add_on_set_parameters_callback(self.on_set_parameters)

    def on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            if p.name == "scenario":
                return SetParametersResult(successful=False,
                                           reason=f"scenario is read-only (got {p.value!r})")
        return SetParametersResult(successful=True)

    def on_graph_check(self) -> None:
        r = self.refusals
        if r.due():
            self.diag_pub.publish(runtime.status_array(
                self, f"refused {r.count} poses so far; last: {r.last}",
                DiagnosticStatus.WARN, r.values()))
        for topic, text in self.watch.check():
            self.get_logger().error(text)
            self.diag_pub.publish(runtime.status_array(self, text, DiagnosticStatus.ERROR,
                                                       {"topic": topic}))

    def on_pose(self, i: int, raw: bytes) -> None:
        self.started = True
        try:
            k, x = convert.decode_position(raw, self.scenario.dimension, self.dt_ns,
                                           self.pose_names[i])
            if k > self.k_max:
                raise convert.ConversionError(f"pose of agent {i} for iteration {k}, beyond "
                                              f"the run's {self.k_max}")
        except convert.ConversionError as exc:
            self.refusals.add(str(exc))
            self.get_logger().warning(f"refused {exc}", throttle_duration_sec=5.0)
            return
        if k <= self.answered[i]:
            return  # duplicate or stale
        self.answered[i] = k
        if k > self.current:  # the first pose of k: the ground truth of the last k is due
            self.announce()
            self.current, self.answered_now = k, 0
        y = self.sensors.read(i, k, float(self.scenario.field.value(x, k)[0]))
        self.meas_pubs[i].publish(convert.encode_scalar(y, k, self.dt_ns) if math.isfinite(y)
                                  else convert.encode_no_reading(k, self.dt_ns))
        if k == self.current:
            self.answered_now += 1
            if self.answered_now == self.scenario.n:
                self.announce()

    def announce(self) -> None:
        """Publish the ground truth of the current iteration, once: after its last
        measurement, off the agents' critical path (or, if a pose of it never came, at the
        first pose of a later one)."""
        k = self.current
        if k <= self.announced:
            return
        self.announced = k
        f = self.scenario.field
        self.min_pub.publish(convert.encode_point(f.minimiser(k), k, self.dt_ns))
        fstar = f.min_value(k)
        self.val_pub.publish(convert.encode_scalar(
            fstar if math.isfinite(fstar) else math.nan, k, self.dt_ns))


def main(args: list[str] | None = None) -> int:
    return runtime.run("zo-field", args, lambda: iter([FieldNode()]),
                       errors=(ScenarioError, ValueError))


if __name__ == "__main__":
    sys.exit(main(sys.argv))
