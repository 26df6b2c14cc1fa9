"""The agent node: one agent of the formation (``/agent_i/agent``).

It hears only its own and its neighbours' poses and measurements, its own range sensor
and ``/clock``; it never hears a non-neighbour except through the range sensor. When it
holds all of them for iteration k it runs :func:`zo_agent.step.agent_step` and
publishes its command and telemetry for k.

Topics (i = ``agent_id``, j ∈ ``neighbours``):
    subscribes ``/agent_i/pose``, ``/agent_j/pose`` (PointStamped),
    ``/agent_i/measurement``, ``/agent_j/measurement`` (Temperature),
    ``/agent_i/proximity`` (PoseArray), ``/clock`` (use_sim_time);
    publishes ``/agent_i/cmd_vel`` (TwistStamped, linear = u/dt),
    ``/agent_i/telemetry`` (JointState) and readiness on ``/diagnostics``.

Parameters (from the launcher's parameters file):
    ``agent_id`` (int, read-only), ``neighbours`` (int[], read-only),
    ``desired_displacements`` (double[], c_ij row by row, read-only), ``dimension``
    (int, read-only), ``dt`` (double, read-only), and the algorithm constants
    ``lipschitz``, ``lipschitz_phi``, ``lambda0``, ``phi_bound``, ``sigma``, ``c``,
    ``potential``, ``r_safe``, ``barrier_margin``, ``barrier_offset``, ``sensing_radius``,
    ``step_fraction``, ``formation_control``, ``min_distance``, ``cond_limit``, which
    can be changed at run time; a bad value is refused with a reason naming it;
    ``neighbour_timeout`` (double, s): how long to wait for a silent neighbour.

Faults: the first valid message per iteration and source wins, duplicates and messages
for finished iterations are ignored. A message that is not valid is refused, counted in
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
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped, PoseArray, TwistStamped
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState, Temperature

from zo_agent.formation import PotentialParams
from zo_agent.step import AgentParams, agent_step
from zo_msgs_py import convert, qos, runtime, topics

FloatArray = np.ndarray
#: Iterations buffered at most (bounds memory against a flood of bogus stamps); the
#: oldest is dropped first. A run that jumps ahead (after a link cut) is still followed.
MAX_PENDING = 64

#: Tunable constants: parameter name → (AgentParams or PotentialParams field, default).
TUNABLE: dict[str, object] = {
    "lipschitz": 1.0, "lipschitz_phi": 1.0, "lambda0": 1.0, "phi_bound": 1.0,
    "sigma": "square", "c": 100.0, "potential": "barrier", "r_safe": 1.0,
    "barrier_margin": 1.5, "barrier_offset": 1.0, "sensing_radius": 4.0,
    "step_fraction": 0.45, "formation_control": True, "min_distance": 1e-6,
    "cond_limit": 1e4,
}


def params_from(values: dict[str, object]) -> AgentParams:
    """AgentParams from parameter values (raises ValueError naming a bad value)."""
    pot = PotentialParams(kind=values["potential"],  # type: ignore[arg-type]
                          r_safe=float(values["r_safe"]),  # type: ignore[arg-type]
                          margin=float(values["barrier_margin"]),  # type: ignore[arg-type]
                          offset=float(values["barrier_offset"]))  # type: ignore[arg-type]
    return AgentParams(
        lipschitz=float(values["lipschitz"]),  # type: ignore[arg-type]
        lipschitz_phi=float(values["lipschitz_phi"]),  # type: ignore[arg-type]
        lambda0=float(values["lambda0"]),  # type: ignore[arg-type]
        phi_bound=float(values["phi_bound"]),  # type: ignore[arg-type]
        sigma=str(values["sigma"]),
        c=float(values["c"]),  # type: ignore[arg-type]
        potential=pot,
        sensing_radius=float(values["sensing_radius"]),  # type: ignore[arg-type]
        step_fraction=float(values["step_fraction"]),  # type: ignore[arg-type]
        formation=bool(values["formation_control"]),
        min_distance=float(values["min_distance"]),  # type: ignore[arg-type]
        cond_limit=float(values["cond_limit"]),  # type: ignore[arg-type]
    )


def agent_parameters(params: AgentParams) -> dict[str, object]:
    """The inverse of :func:`params_from` (what the launcher writes)."""
    p = params.potential
    return {
        "lipschitz": params.lipschitz, "lipschitz_phi": params.lipschitz_phi,
        "lambda0": params.lambda0, "phi_bound": params.phi_bound, "sigma": params.sigma,
        "c": params.c, "potential": p.kind, "r_safe": p.r_safe, "barrier_margin": p.margin,
        "barrier_offset": p.offset, "sensing_radius": params.sensing_radius,
        "step_fraction": params.step_fraction, "formation_control": params.formation,
        "min_distance": params.min_distance, "cond_limit": params.cond_limit,
    }


@dataclass
class _Inputs:
    """What agent i has received for one iteration."""

    m: int
    d: int
    since: float = field(default_factory=time.monotonic)
    x_self: FloatArray | None = None
    y_self: float | None = None
    proximity: FloatArray | None = None
    x_nb: FloatArray = field(init=False)
    y_nb: FloatArray = field(init=False)
    have_x: np.ndarray = field(init=False)
    have_y: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.x_nb = np.full((self.m, self.d), np.nan)
        self.y_nb = np.full(self.m, np.nan)
        self.have_x = np.zeros(self.m, bool)
        self.have_y = np.zeros(self.m, bool)

    def complete(self) -> bool:
        return (self.x_self is not None and self.y_self is not None
                and self.proximity is not None and bool(self.have_x.all())
                and bool(self.have_y.all()))


class AgentNode(Node):
    """See the module docstring."""

    def __init__(self, agent_id: int, **kwargs: object) -> None:
        super().__init__(topics.AGENT_NODE, namespace=topics.namespace(agent_id),
                         **kwargs)  # type: ignore[arg-type]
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
        for name, default in TUNABLE.items():
            self.declare_parameter(name, default, ParameterDescriptor(
                description=f"algorithm constant {name}"))
        self.declare_parameter("neighbour_timeout", 2.0, ParameterDescriptor(
            description="seconds to wait for a silent neighbour before acting without it"))
        self.agent_id = int(self.get_parameter("agent_id").value)
        if self.agent_id != agent_id:
            raise ValueError(f"agent_id parameter {self.agent_id} does not match the node's "
                             f"namespace agent {agent_id}")
        try:
            self.neighbours = [int(j) for j in self.get_parameter("neighbours").value]
            flat = list(self.get_parameter("desired_displacements").value)
        except (ParameterException, TypeError) as exc:
            raise ValueError(f"agent {agent_id}: neighbours and desired_displacements "
                             f"parameters are required ({exc})") from exc
        self.d = int(self.get_parameter("dimension").value)
        m = len(self.neighbours)
        if len(flat) != m * self.d:
            raise ValueError(f"agent {agent_id} has {m} neighbours in {self.d}-D but "
                             f"{len(flat)} desired displacement values (need {m * self.d})")
        self.c_nb = np.asarray(flat, dtype=np.float64).reshape(m, self.d)
        self.dt = float(self.get_parameter("dt").value)
        self.dt_ns = convert.dt_nanoseconds(self.dt)
        self.params = params_from({n: self.get_parameter(n).value for n in TUNABLE})
        self.slot = {j: s for s, j in enumerate(self.neighbours)}
        self.k_max = int(self.get_parameter("iterations").value) or None
        n_agents = int(self.get_parameter("agents").value)
        #: Largest range reading accepted, in CDR bytes (checked before decoding).
        self.max_proximity = (convert.proximity_bytes(n_agents - 1, agent_id)
                              if n_agents > 0 else None)
        self.pending: dict[int, _Inputs] = {}
        self.last_done = -1
        self.refused = 0
        self.timeouts = 0
        #: Input topic → number of publishers it must have (the hub's or the field's).
        self.inputs: list[str] = []

        self.ready = runtime.Readiness()
        self.said_ready = False
        i = agent_id
        # Raw subscriptions: the callbacks decode the CDR bytes (zo_msgs_py.convert, faster
        # than rclpy's message objects).
        for j in (i, *self.neighbours):
            s1 = self.create_subscription(PointStamped, topics.pose(j),
                                          functools.partial(self.on_pose, j), qos.LOCKSTEP,
                                          raw=True)
            s2 = self.create_subscription(Temperature, topics.measurement(j),
                                          functools.partial(self.on_measurement, j),
                                          qos.LOCKSTEP, raw=True)
            self.ready.expect_publishers(s1, 1)
            self.ready.expect_publishers(s2, 1)
        prox = self.create_subscription(PoseArray, topics.proximity(i), self.on_proximity,
                                        qos.LOCKSTEP, raw=True)
        self.ready.expect_publishers(prox, 1)
        self.cmd_pub = self.create_publisher(TwistStamped, topics.command(i), qos.LOCKSTEP)
        self.tel_pub = self.create_publisher(JointState, topics.telemetry(i), qos.LOCKSTEP)
        self.ready.expect_subscribers(self.cmd_pub, 1)
        self.ready.expect_subscribers(self.tel_pub, 1)
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                              qos.DIAGNOSTICS)
        self.inputs = [topics.pose(i), topics.measurement(i), topics.proximity(i)]
        self.inputs += [t for j in self.neighbours for t in (topics.pose(j),
                                                             topics.measurement(j))]
        self.heartbeat = runtime.steady_timer(self, 0.2, self.on_heartbeat)
        self.watchdog = runtime.steady_timer(self, 0.05, self.on_watchdog)
        self.watch = runtime.PublisherWatch(self, self.inputs)
        self.graph_check = runtime.steady_timer(self, 1.0, self.on_graph_check)
        self.add_on_set_parameters_callback(self.on_set_parameters)

    # -- parameters ---------------------------------------------------------------------

    def on_set_parameters(self, changes: list[Parameter]) -> SetParametersResult:
        values = {n: self.get_parameter(n).value for n in TUNABLE}
        for p in changes:
            if p.name == "neighbour_timeout" and not (
                    isinstance(p.value, float) and math.isfinite(p.value) and p.value > 0):
                return SetParametersResult(
                    successful=False,
                    reason=f"neighbour_timeout must be a number > 0, got {p.value!r}")
            if p.name in TUNABLE:
                values[p.name] = p.value
        try:
            new = params_from(values)
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.params = new
        return SetParametersResult(successful=True)

    # -- inputs ---------------------------------------------------------------------------

    def _inputs(self, k: int, what: str) -> _Inputs | None:
        if k <= self.last_done:
            return None  # stale or duplicate: that iteration is done
        if self.k_max is not None and k > self.k_max:
            self._refuse(f"{what} for iteration {k}, beyond the run's {self.k_max}")
            return None
        got = self.pending.get(k)
        if got is None:
            if len(self.pending) >= MAX_PENDING:
                del self.pending[min(self.pending)]  # bounded: the oldest goes first
            got = self.pending[k] = _Inputs(len(self.neighbours), self.d)
        return got

    def _refuse(self, what: str) -> None:
        self.refused += 1
        self.get_logger().warning(f"refused {what}", throttle_duration_sec=5.0)

    def on_pose(self, j: int, raw: bytes) -> None:
        try:
            k, x = convert.decode_point(raw, self.d, self.dt_ns)
            convert.check_position(x, f"pose of agent {j} at iteration {k}")
        except convert.ConversionError as exc:
            self._refuse(f"pose of agent {j}: {exc}")
            return  # not heard: a valid pose may still come, or the watchdog acts
        got = self._inputs(k, f"pose of agent {j}")
        if got is None:
            return
        if j == self.agent_id:
            if got.x_self is not None:
                return  # first wins
            got.x_self = x
        else:
            s = self.slot[j]
            if got.have_x[s]:
                return
            got.x_nb[s] = x
            got.have_x[s] = True
        self._maybe_act(k)

    def on_measurement(self, j: int, raw: bytes) -> None:
        try:
            k, y = convert.decode_scalar(raw, self.dt_ns)
            convert.check_reading(y, f"measurement of agent {j} at iteration {k}")
        except convert.ConversionError as exc:
            self._refuse(f"measurement of agent {j}: {exc}")
            return
        got = self._inputs(k, f"measurement of agent {j}")
        if got is None:
            return
        if j == self.agent_id:
            if got.y_self is not None:
                return
            got.y_self = y
        else:
            s = self.slot[j]
            if got.have_y[s]:
                return
            got.y_nb[s] = y
            got.have_y[s] = True
        self._maybe_act(k)

    def on_proximity(self, raw: bytes) -> None:
        if self.max_proximity is not None and len(raw) > self.max_proximity:
            self._refuse(f"range reading of {len(raw)} bytes: more poses than there are "
                         "other agents")
            return
        try:
            k, rel = convert.decode_proximity(raw, self.d, self.dt_ns)
            convert.check_position(rel, f"range reading at iteration {k}")
        except convert.ConversionError as exc:
            self._refuse(f"range reading: {exc}")
            return
        got = self._inputs(k, "range reading")
        if got is None or got.proximity is not None:
            return
        got.proximity = rel
        self._maybe_act(k)

    def on_watchdog(self) -> None:
        """Act without neighbours that stay silent for ``neighbour_timeout`` seconds."""
        if not self.pending:
            return
        k = min(self.pending)
        got = self.pending[k]
        if got.x_self is None or got.y_self is None or got.proximity is None:
            return
        timeout = float(self.get_parameter("neighbour_timeout").value)
        if time.monotonic() - got.since < timeout:
            return
        silent = [j for j, s in self.slot.items() if not (got.have_x[s] and got.have_y[s])]
        self.timeouts += 1
        msg = (f"iteration {k}: no pose or measurement from neighbours {silent} within "
               f"{timeout:g} s; acting without them")
        self.get_logger().warning(msg, throttle_duration_sec=5.0)
        self.diag_pub.publish(runtime.status_array(
            self, msg, DiagnosticStatus.WARN, {"iteration": str(k),
                                               "neighbours": ",".join(map(str, silent))}))
        self._maybe_act(k, force=True)

    def on_graph_check(self) -> None:
        """Flag input topics with more than their one legitimate publisher."""
        for topic, msg in self.watch.check():
            self.get_logger().error(msg)
            self.diag_pub.publish(runtime.status_array(self, msg, DiagnosticStatus.ERROR,
                                                       {"topic": topic}))

    # -- the step -----------------------------------------------------------------------

    def _maybe_act(self, k: int, force: bool = False) -> None:
        got = self.pending[k]
        if not (got.complete() or force):
            return
        assert got.x_self is not None and got.y_self is not None and got.proximity is not None
        r = agent_step(got.x_self, got.y_self, got.x_nb, got.y_nb, self.c_nb, got.proximity,
                       self.params)
        self.last_done = k
        for old in [kk for kk in self.pending if kk <= k]:
            del self.pending[old]
        values = {"lambda": r.lam, "alpha": r.alpha, "alpha_eff": r.alpha_eff, "phi": r.phi,
                  "delta": r.delta, "delta_bar": r.delta_bar, "status": float(int(r.status)),
                  "n_used": float(r.n_used), "refused": float(self.refused),
                  "timeouts": float(self.timeouts), "rogue_topics": float(len(self.watch.flagged))}
        # Telemetry first: it is on its way before the command that may end the run.
        self.tel_pub.publish(convert.encode_telemetry(values, r.grad_est, r.grad_phi, k,
                                                      self.dt_ns, self.agent_id))
        self.cmd_pub.publish(convert.encode_command(r.u, k, self.dt, self.dt_ns))
        # An iteration that became complete while this one waited is acted on now.
        nxt = min(self.pending, default=None)
        if nxt is not None and self.pending[nxt].complete():
            self._maybe_act(nxt)

    def on_heartbeat(self) -> None:
        if self.last_done >= 0:
            self.heartbeat.cancel()
            return
        missing = self.ready.missing()
        msg = runtime.READY if not missing else "waiting: " + "; ".join(missing)
        if not missing and not self.said_ready:
            self.said_ready = True
            self.get_logger().info("ready: every endpoint matched its peers")
        self.diag_pub.publish(runtime.status_array(self, msg))


def main(args: list[str] | None = None) -> int:
    """``zo-agent --ids 0[,1,…] --ros-args --params-file FILE``: one process, one
    executor, one node per id (several ids for large n)."""
    argv = sys.argv if args is None else args
    non_ros = rclpy.utilities.remove_ros_args(args=argv)
    parser = argparse.ArgumentParser(prog="zo-agent")
    parser.add_argument("--ids", required=True,
                        help="comma-separated agent ids to host in this process")
    opts = parser.parse_args(non_ros[1:])
    try:
        ids = [int(s) for s in opts.ids.split(",") if s != ""]
    except ValueError:
        print(f"zo-agent: --ids must be integers, got {opts.ids!r}", file=sys.stderr)
        return 2
    return runtime.run("zo-agent", argv, lambda: (AgentNode(i) for i in ids))


if __name__ == "__main__":
    sys.exit(main())
