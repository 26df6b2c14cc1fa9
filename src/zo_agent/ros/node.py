"""The agent node: one agent of the formation (``/agent_i/agent``).

It hears only its own and its neighbours' poses and measurements and its own range sensor;
it never hears a non-neighbour except through the range sensor. When it
holds all of them for iteration k it runs :func:`zo_agent.core.step.agent_step` and
publishes its command and telemetry for k.

Topics (i = ``agent_id``, j ∈ ``neighbours``):
    subscribes ``/agent_i/pose``, ``/agent_j/pose`` (PointStamped),
    ``/agent_i/measurement``, ``/agent_j/measurement`` (Temperature),
    ``/agent_i/proximity`` (PoseArray); time comes from their stamps (iterations), so the
    launcher sets ``use_sim_time`` false and the node does not subscribe ``/clock``;
    publishes ``/agent_i/cmd_vel`` (TwistStamped, linear = u/dt),
    ``/agent_i/telemetry`` (JointState) and readiness on ``/diagnostics``.

Parameters (from the launcher's parameters file):
    ``agent_id`` (int, read-only), ``neighbours`` (int[], read-only),
    ``desired_displacements`` (double[], c_ij row by row, read-only), ``dimension``
    (int, read-only), ``dt`` (double, read-only), and the algorithm constants of
    :data:`zo_agent.core.params.PARAMETERS`, declared with their range and documentation
    (``ros2 param describe``); those the hub depends on too are read-only, the others can
    be changed at run time, and a bad value is refused with a reason naming it;
    ``neighbour_timeout`` (double, s): how long to wait for a silent neighbour (looked for
    every eighth of it, at most every :data:`WATCHDOG_PERIOD` seconds).

Faults: what is heard is kept by :class:`zo_agent.ros.inputs.InputBuffer` (first valid
message per iteration and source wins; duplicates and messages for finished iterations are
ignored). A message that is not valid is refused, counted in
telemetry ``refused``, and does not count as heard, so a forged one cannot displace the
real one that follows: bytes that are not the message, a stamp that is not an iteration
or lies beyond the run (parameter ``iterations``), a non-finite or implausible value
(:data:`zo_msgs_py.convert.MAX_COORDINATE`, ``MAX_READING``), z ≠ 0 in 2-D, a range
reading of more poses than there are other agents (parameter ``agents``). When the agent's own
inputs are complete but a neighbour stays silent for ``neighbour_timeout`` seconds, it
acts without that neighbour (``timeouts``; formation-only while fewer than d remain) and
says so on ``/diagnostics``. Once a second it checks the graph: an input topic with more
than one publisher (a stray or rogue node) is flagged (``rogue_topics``, ``/diagnostics``).
rclpy does not tell a message's publisher, so such messages cannot be told apart beyond
first-wins per iteration.

``--catch-up`` (the launcher's replacement for an agent that heard nothing of iteration 0,
:mod:`zo_field.launch.stall`): the inputs are subscribed transient local
(:data:`zo_msgs_py.qos.LOCKSTEP_INPUTS`), so the iteration in progress, sent before the
node existed, arrives from the publishers' history. ``ZO_FAULT_DEAF_AGENTS``
(:data:`zo_msgs_py.runtime.FAULT_DEAF`, tests only) makes a listed agent without
``--catch-up`` drop every input.
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
from collections.abc import Callable

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped, PoseArray, TwistStamped
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState, Temperature

from zo_agent.core import scalar
from zo_agent.core.params import CONSTANT_LIMIT, PARAMETERS, ParameterSpec
from zo_agent.core.step import AgentParams, StepResult, agent_step
from zo_agent.ros.inputs import InputBuffer, Refused
from zo_msgs_py import convert, qos, runtime, topics

#: Longest period of the watchdog that looks for silent neighbours. Each timer callback
#: wakes the process (about 0.2 ms of CPU): the 20 Hz it had cost an idle agent 4.6 ms of
#: CPU per second, 4 Hz costs 0.9 ms (``python -m bench.spin``).
WATCHDOG_PERIOD = 0.25


def descriptor(p: ParameterSpec) -> ParameterDescriptor:
    """The ROS descriptor of one row of the parameter table: its documentation, its range
    (the closed hull; the node's validator also refuses an open end) and read-only-ness."""
    desc = ParameterDescriptor(description=f"{p.doc}; {p.why}"
                               + ("" if p.runtime else "; read-only: the hub depends on it too"),
                               read_only=not p.runtime)
    if p.kind is float:
        low = p.low if p.low is not None else -CONSTANT_LIMIT
        if p.positive:
            low = 1.0 / CONSTANT_LIMIT
        high = p.high if p.high is not None else CONSTANT_LIMIT
        desc.floating_point_range = [FloatingPointRange(from_value=low, to_value=high, step=0.0)]
    elif p.choices:
        desc.additional_constraints = f"one of {', '.join(p.choices)}"
    return desc


class AgentNode(Node):
    """See the module docstring."""

    def __init__(self, agent_id: int, catch_up: bool = False, **kwargs: object) -> None:
        super().__init__(topics.AGENT_NODE, namespace=topics.namespace(agent_id),
                         **kwargs)  # type: ignore[arg-type]
        #: Whether its inputs are subscribed transient local (``--catch-up``).
        self.catch_up = catch_up
        self._declare_parameters(agent_id)
        self.agent_id = agent_id
        self.neighbours, self.c_nb = self._formation()
        self.d = self.c_nb.shape[1]
        self.dt = float(self.get_parameter("dt").value)
        self.dt_ns = convert.dt_nanoseconds(self.dt)
        self.params = self.make_params(self._values())
        self.buffer = InputBuffer(agent_id, self.neighbours, self.d,
                                  int(self.get_parameter("iterations").value) or None)
        n_agents = int(self.get_parameter("agents").value)
        #: Largest range reading accepted, in CDR bytes (checked before decoding).
        self.max_proximity = (convert.proximity_bytes(n_agents - 1, agent_id)
                              if n_agents > 0 else None)
        self.refused = 0
        self.timeouts = 0
        #: What each source's pose and measurement are called in a refusal (made once: the
        #: input callbacks run for every message).
        self.names = {j: (f"pose of agent {j}", f"measurement of agent {j}")
                      for j in (agent_id, *self.neighbours)}
        self.ready = runtime.Readiness()
        self._create_endpoints()
        self.heartbeat = runtime.Heartbeat(self, self.ready, self.diag_pub, self.has_stepped,
                                           detail=lambda: {"inputs": self.buffer.lacking()})
        self.watchdog = runtime.steady_timer(self, self._watchdog_period(), self.on_watchdog)
        #: The input topics, each of which must have its one publisher (hub's or field's).
        self.inputs = [topics.pose(agent_id), topics.measurement(agent_id),
                       topics.proximity(agent_id)]
        self.inputs += [t for j in self.neighbours for t in (topics.pose(j),
                                                             topics.measurement(j))]
        self.watch = runtime.PublisherWatch(self, self.inputs)
        self.graph_check = runtime.steady_timer(self, 1.0, self.on_graph_check)
        self.add_on_set_parameters_callback(self.on_set_parameters)

    def _watchdog_period(self, timeout: float | None = None) -> float:
        """How often to look for silent neighbours: an eighth of ``neighbour_timeout``, at
        most :data:`WATCHDOG_PERIOD` (an agent acts at most that much after the timeout)."""
        if timeout is None:
            timeout = float(self.get_parameter("neighbour_timeout").value)
        return min(WATCHDOG_PERIOD, max(timeout / 8.0, 0.01))

    def _declare_parameters(self, agent_id: int) -> None:
        ro = ParameterDescriptor(read_only=True)
        self.declare_parameter("agent_id", agent_id, ro)
        self.declare_parameter("neighbours", Parameter.Type.INTEGER_ARRAY, ro)
        self.declare_parameter("desired_displacements", Parameter.Type.DOUBLE_ARRAY, ro)
        self.declare_parameter("dimension", 2, ro)
        self.declare_parameter("dt", 0.1, ro)
        self.declare_parameter("iterations", 0, ParameterDescriptor(
            read_only=True, description="the run's iteration count K (0: unknown); inputs "
                                        "stamped beyond it are refused"))
        self.declare_parameter("agents", 0, ParameterDescriptor(
            read_only=True, description="agents in the run (0: unknown); a range reading of "
                                        "more than agents - 1 poses is refused"))
        for p in PARAMETERS:  # defaults from the table; the launcher's file sets them all
            self.declare_parameter(p.name, 1.0 if p.default is None else p.default,
                                   descriptor(p))
        self.declare_parameter("neighbour_timeout", 2.0, ParameterDescriptor(
            description="seconds to wait for a silent neighbour before acting without it"))
        given = int(self.get_parameter("agent_id").value)
        if given != agent_id:
            raise ValueError(f"agent_id parameter {given} does not match the node's "
                             f"namespace agent {agent_id}")

    def _formation(self) -> tuple[list[int], np.ndarray]:
        """The neighbours and the desired displacements c_ij, (m, d), from the parameters."""
        agent_id = int(self.get_parameter("agent_id").value)
        try:
            neighbours = [int(j) for j in self.get_parameter("neighbours").value]
            flat = list(self.get_parameter("desired_displacements").value)
        except (ParameterException, TypeError) as exc:
            raise ValueError(f"agent {agent_id}: neighbours and desired_displacements "
                             f"parameters are required ({exc})") from exc
        d = int(self.get_parameter("dimension").value)
        m = len(neighbours)
        if len(flat) != m * d:
            raise ValueError(f"agent {agent_id} has {m} neighbours in {d}-D but "
                             f"{len(flat)} desired displacement values (need {m * d})")
        return neighbours, np.asarray(flat, dtype=np.float64).reshape(m, d)

    def _create_endpoints(self) -> None:
        i = self.agent_id
        lockstep = qos.LOCKSTEP.profile
        # A replacement asks for what was sent before it existed (qos.LOCKSTEP_INPUTS).
        inputs = qos.LOCKSTEP_INPUTS.profile if self.catch_up else lockstep
        deaf = runtime.injected_deafness(i, self.catch_up)
        if deaf:
            self.get_logger().warning(f"{deaf}: this process drops every input (a fault "
                                      "injected for a test)")

        def heard(callback: Callable[..., None]) -> Callable[..., None]:
            return (lambda *_: None) if deaf else callback

        # Raw subscriptions: the callbacks decode the CDR bytes (zo_msgs_py.convert, faster
        # than rclpy's message objects).
        for j in (i, *self.neighbours):
            s1 = self.create_subscription(PointStamped, topics.pose(j),
                                          heard(functools.partial(self.on_pose, j)), inputs,
                                          raw=True)
            s2 = self.create_subscription(Temperature, topics.measurement(j),
                                          heard(functools.partial(self.on_measurement, j)),
                                          inputs, raw=True)
            self.ready.expect_publishers(s1, 1)
            self.ready.expect_publishers(s2, 1)
        prox = self.create_subscription(PoseArray, topics.proximity(i),
                                        heard(self.on_proximity), inputs, raw=True)
        self.ready.expect_publishers(prox, 1)
        self.cmd_pub = self.create_publisher(TwistStamped, topics.command(i), lockstep)
        self.tel_pub = self.create_publisher(JointState, topics.telemetry(i), lockstep)
        self.ready.expect_subscribers(self.cmd_pub, 1)
        self.ready.expect_subscribers(self.tel_pub, 1)
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                              qos.DIAGNOSTICS.profile)

    # -- parameters ---------------------------------------------------------------------

    def make_params(self, values: dict[str, object]) -> AgentParams:
        """The constants the step uses, from the parameter values (validated)."""
        return AgentParams.from_values(values)

    def _values(self) -> dict[str, object]:
        return {p.name: self.get_parameter(p.name).value for p in PARAMETERS}

    def on_set_parameters(self, changes: list[Parameter]) -> SetParametersResult:
        values = self._values()
        for p in changes:
            if p.name == "neighbour_timeout" and not (
                    isinstance(p.value, float) and math.isfinite(p.value) and p.value > 0):
                return SetParametersResult(
                    successful=False,
                    reason=f"neighbour_timeout must be a number > 0, got {p.value!r}")
            if p.name in values:
                values[p.name] = p.value
        try:
            new = self.make_params(values)
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.params = new
        for p in changes:
            if p.name == "neighbour_timeout":
                self.watchdog.timer_period_ns = round(self._watchdog_period(p.value) * 1e9)
        return SetParametersResult(successful=True)

    # -- inputs ---------------------------------------------------------------------------

    def _refuse(self, what: str) -> None:
        self.refused += 1
        self.get_logger().warning(f"refused {what}", throttle_duration_sec=5.0)

    def _offer(self, add: Callable[..., int | None], *args: object) -> None:
        try:
            k = add(*args)
        except Refused as exc:
            self._refuse(str(exc))
            return
        if k is not None:
            self._act(k)

    def offer_pose(self, j: int, k: int, x: np.ndarray) -> None:
        self._offer(self.buffer.pose, j, k, x)

    def offer_measurement(self, j: int, k: int, y: float) -> None:
        self._offer(self.buffer.measurement, j, k, y)

    def offer_proximity(self, k: int, rel: np.ndarray) -> None:
        self._offer(self.buffer.proximity, k, rel)

    def has_stepped(self) -> bool:
        """Whether this agent has acted at least once (the heartbeat's "started")."""
        return self.buffer.last_done >= 0

    def on_pose(self, j: int, raw: bytes) -> None:
        try:
            k, x = convert.decode_position(raw, self.d, self.dt_ns, self.names[j][0])
        except convert.ConversionError as exc:
            self._refuse(f"pose of agent {j}: {exc}")
            return  # not heard: a valid pose may still come, or the watchdog acts
        self.offer_pose(j, k, x)

    def on_measurement(self, j: int, raw: bytes) -> None:
        try:
            # NaN: the field's "no reading" (a lost or invalid sensor value), heard as such
            # and left to the core, which treats it as a missing value.
            k, y = convert.decode_measurement(raw, self.dt_ns, self.names[j][1])
        except convert.ConversionError as exc:
            self._refuse(f"measurement of agent {j}: {exc}")
            return
        self.offer_measurement(j, k, y)

    def on_proximity(self, raw: bytes) -> None:
        if self.max_proximity is not None and len(raw) > self.max_proximity:
            self._refuse(f"range reading of {len(raw)} bytes: more poses than there are "
                         "other agents")
            return
        try:
            k, rel = convert.decode_proximity(raw, self.d, self.dt_ns)
            convert.check_position(rel, "range reading", k)
        except convert.ConversionError as exc:
            self._refuse(f"range reading: {exc}")
            return
        self.offer_proximity(k, rel)

    def on_watchdog(self) -> None:
        """Act without neighbours that stay silent for ``neighbour_timeout`` seconds."""
        timeout = float(self.get_parameter("neighbour_timeout").value)
        late = self.buffer.overdue(timeout)
        if late is None:
            return
        k, silent = late
        self.timeouts += 1
        msg = (f"iteration {k}: no pose or measurement from neighbours {silent} within "
               f"{timeout:g} s; acting without them")
        self.get_logger().warning(msg, throttle_duration_sec=5.0)
        self.diag_pub.publish(runtime.status_array(
            self, msg, DiagnosticStatus.WARN, {"iteration": str(k),
                                               "neighbours": ",".join(map(str, silent))}))
        self._act(k)

    def on_graph_check(self) -> None:
        """Flag input topics with more than their one legitimate publisher."""
        for topic, msg in self.watch.check():
            self.get_logger().error(msg)
            self.diag_pub.publish(runtime.status_array(self, msg, DiagnosticStatus.ERROR,
                                                       {"topic": topic}))

    # -- the step -----------------------------------------------------------------------

    def _act(self, k: int | None) -> None:
        """Step on iteration k's inputs, then on any later iteration already complete."""
        while k is not None:
            got = self.buffer.take(k)
            assert got.x_self is not None and got.y_self is not None
            assert got.proximity is not None
            r = agent_step(got.x_self, got.y_self, got.x_nb, got.y_nb, self.c_nb,
                           got.proximity, self.params)
            self.publish_step(r, k, self.dt)
            k = self.buffer.next_complete()

    def publish_step(self, r: StepResult, k: int, step_period: float,
                     inputs: dict[str, float] | None = None) -> None:
        """Telemetry and command (velocity u / step_period) of one step, stamped k;
        ``inputs``: extra telemetry values (real time: the stamps the step used)."""
        values = {"lambda": r.lam, "alpha": r.alpha, "alpha_eff": r.alpha_eff,
                  "phi": r.phi, "delta": r.delta, "delta_bar": r.delta_bar,
                  "status": float(int(r.status)), "n_used": float(r.n_used),
                  "refused": float(self.refused), "timeouts": float(self.timeouts),
                  "rogue_topics": float(len(self.watch.flagged))}
        # Telemetry first: it is on its way before the command that may end the run.
        self.tel_pub.publish(convert.encode_telemetry(values, r.grad_est, r.grad_phi, k,
                                                      self.dt_ns, self.agent_id, inputs))
        self.cmd_pub.publish(convert.encode_command(r.u, k, step_period, self.dt_ns))



def main(args: list[str] | None = None, node_class: type[AgentNode] = AgentNode,
         prog: str = "zo-agent") -> int:
    """``zo-agent --ids 0[,1,…] --ros-args --params-file FILE``: one process, one
    executor, one node (``node_class``) per id (several ids for large n)."""
    argv = sys.argv if args is None else args
    non_ros = rclpy.utilities.remove_ros_args(args=argv)
    parser = argparse.ArgumentParser(prog=prog)
    parser.add_argument("--ids", required=True,
                        help="comma-separated agent ids to host in this process")
    parser.add_argument("--catch-up", action="store_true",
                        help="subscribe the inputs transient local, to get those of the "
                             "iteration in progress (the launcher's replacement for an agent "
                             "that heard nothing of iteration 0)")
    opts = parser.parse_args(non_ros[1:])
    try:
        ids = [int(s) for s in opts.ids.split(",") if s != ""]
    except ValueError:
        print(f"{prog}: --ids must be integers, got {opts.ids!r}", file=sys.stderr)
        return 2
    scalar.warm_up()  # the compiled step (numba's cache), before the process joins DDS
    return runtime.run(prog, argv, lambda: (node_class(i, catch_up=opts.catch_up)
                                            for i in ids))


if __name__ == "__main__":
    sys.exit(main())
