"""A recorded run read back from its bag into arrays (rosbags ``AnyReader``, Jazzy types).

Messages are placed by iteration k = stamp / dt (exactly, as the nodes require), so the
arrays do not depend on the order in which they were received; they are decoded by the
nodes' own converters (:mod:`zo_msgs_py.convert`). :func:`to_result` turns a run into a
:class:`zo_field.sim.SimResult`, so that the simulator's metrics and figures apply to it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml
from rosbags.highlevel import AnyReader

from zo_agent.core.estimator import EstimateStatus
from zo_agent.core.step import accepted_step
from zo_field.bag.recorder import SCENARIO_ATTACHMENT, read_attachments
from zo_field.sim import SimResult, certified_bound
from zo_field.world.scenario import Scenario, ScenarioError, parse
from zo_msgs_py import convert, topics
from zo_msgs_py.convert import TYPESTORE
from zo_msgs_py.units import displacement

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ParameterChange:
    """A parameter set at run time (``ros2 param set``), from /parameter_events.

    Attributes:
        node: Fully qualified node name, e.g. ``/agent_3/agent``.
        iteration: The iteration in progress when the hub recorded the event: the last whose
            poses it had published by then (the nodes take time from their inputs' stamps,
            not from a clock, so the event's own stamp is wall time).
        name: Parameter name.
        value: Its new value.
    """

    node: str
    iteration: int
    name: str
    value: Any


def _parameter_value(v: Any) -> Any:
    """The Python value of an rcl_interfaces/msg/ParameterValue (None if unset)."""
    return {1: v.bool_value, 2: v.integer_value, 3: v.double_value, 4: v.string_value,
            5: bytes(v.byte_array_value), 6: list(v.bool_array_value),
            7: list(v.integer_array_value), 8: list(v.double_array_value),
            9: list(v.string_array_value)}.get(int(v.type))


def _parameter_changes(msg: Any) -> list[tuple[str, str, Any]]:
    """(node, name, value) of every parameter an /parameter_events message changed."""
    return [(str(msg.node), str(p.name), _parameter_value(p.value))
            for p in msg.changed_parameters]


@dataclass
class RunRecord:
    """What a bag holds, by iteration. K = number of iterations with commands.

    Attributes:
        x: Poses, (K + 1, n, d), NaN where missing.
        y: Measurements, (K + 1, n); NaN where missing or where the field sent "no reading"
            (a lost or invalid sensor value: :func:`zo_msgs_py.convert.encode_no_reading`).
        u: Commands as displacements (linear · dt), (K, n, d).
        telemetry: name → (K, n) array (see :func:`zo_msgs_py.topics.telemetry_names`).
        x_star: Ground-truth minimiser, (K + 1, d).
        f_star: Ground-truth minimum, (K + 1,).
        proximity: (k, i) → range reading, (s, d) relative positions.
        velocity: (k, i) → the recorded command's linear velocity, (d,).
        counts: Messages per topic.
        events: Diagnostic statuses of level WARN or above: (name, message).
        refused: Messages of the bag left out as their receivers would refuse them, per
            topic (or per kind for stamps after the run's last poses).
        reported_refusals: The latest ``refused`` count each node reported on
            /diagnostics (the field's poses, the hub's commands), by node name.
        parameter_changes: Run-time parameter changes found on /parameter_events.
        y_heard: (K + 1, n), where a measurement was recorded, "no reading" included.
        inputs: Real time: (tick, i) → the telemetry after the lockstep's names (the step
            period and the tick of each input the step used, :data:`topics.REALTIME_TELEMETRY`).
        log_times: ``"pose"`` and ``"cmd"`` → (iteration, agent) → when the hub recorded it
            (ns, the hub's clock: its own poses as it published them, commands as received).
    """

    x: FloatArray
    y: FloatArray
    u: FloatArray
    telemetry: dict[str, FloatArray]
    x_star: FloatArray
    f_star: FloatArray
    proximity: dict[tuple[int, int], FloatArray] = field(default_factory=dict)
    velocity: dict[tuple[int, int], FloatArray] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    events: list[tuple[str, str]] = field(default_factory=list)
    refused: dict[str, int] = field(default_factory=dict)
    reported_refusals: dict[str, int] = field(default_factory=dict)
    parameter_changes: list[ParameterChange] = field(default_factory=list)
    y_heard: npt.NDArray[np.bool_] | None = None
    inputs: dict[tuple[int, int], dict[str, float]] = field(default_factory=dict)
    log_times: dict[str, dict[tuple[int, int], int]] = field(default_factory=dict)

    @property
    def iterations(self) -> int:
        return int(self.u.shape[0])


class _Readers:
    """Decoders of one run's agent topics: the nodes' own converters and checks, so a
    message the nodes would refuse is refused here too (then counted, never placed)."""

    def __init__(self, d: int, dt: float, max_step: float) -> None:
        self.d, self.dt, self.dt_ns, self.max_step = d, dt, convert.dt_nanoseconds(dt), max_step
        self.names = topics.telemetry_names(d)

    def pose(self, raw: bytes) -> tuple[int, Any]:
        return convert.decode_position(raw, self.d, self.dt_ns, "pose")

    def meas(self, raw: bytes) -> tuple[int, Any]:
        return convert.decode_measurement(raw, self.dt_ns)

    def cmd(self, raw: bytes) -> tuple[int, Any]:
        msg = convert.decode_message(raw, topics.COMMAND_TYPE)
        k = convert.iteration_of(msg.header.stamp, self.dt_ns)
        v = msg.twist.linear
        vel = np.array((v.x, v.y, v.z)[:self.d])
        u = displacement(vel, self.dt)
        norm = float(np.linalg.norm(u))
        if not (np.isfinite(norm) and norm <= self.max_step):
            raise convert.ConversionError(f"|u| = {norm:.6g}")
        return k, (vel, u)

    def prox(self, raw: bytes) -> tuple[int, Any]:
        k, rel = convert.decode_proximity(raw, self.d, self.dt_ns)
        convert.check_position(rel, "range reading")
        return k, rel

    def tel(self, raw: bytes) -> tuple[int, Any]:
        msg = convert.decode_message(raw, topics.TELEMETRY_TYPE)
        k = convert.iteration_of(msg.header.stamp, self.dt_ns)
        names = list(msg.name)
        extra = names[len(self.names):]
        if (names[:len(self.names)] != self.names or len(msg.position) != len(names)
                or not all(n in topics.REALTIME_TELEMETRY or n.startswith("input_agent_")
                           for n in extra)):
            raise convert.ConversionError("telemetry with other names")
        return k, convert.telemetry_values(msg)

    def point(self, raw: bytes) -> tuple[int, Any]:
        return convert.decode_point(raw, self.d, self.dt_ns)

    def scalar(self, raw: bytes) -> tuple[int, Any]:
        return convert.decode_scalar(raw, self.dt_ns)


def read_run(bag: Path, n: int, d: int, dt: float, max_step: float = math.inf) -> RunRecord:
    """Read a bag recorded by the hub.

    A bag holds what was on the wire, so also what a stray or forged publisher sent. Each
    agent topic is read as its receiver reads it: the first valid message per iteration
    wins, and messages with a stamp that is not an iteration, a value the nodes refuse, a
    command longer than ``max_step`` or an iteration after the hub's last poses are
    counted in :attr:`RunRecord.refused` and left out.

    Args:
        bag: The bag folder.
        n: Number of agents.
        d: Dimension.
        dt: Seconds per iteration (as in the scenario).
        max_step: Longest command the hub accepts (its ``max_step``).
    """
    rd = _Readers(d, dt, max_step)
    scan = _Scan({k: {} for k in ("pose", "meas", "cmd", "tel", "prox", "xs", "fs")})
    route: dict[str, tuple[str, int, Any]] = {
        topics.FIELD_MINIMISER: ("xs", 0, rd.point), topics.FIELD_MIN_VALUE: ("fs", 0, rd.scalar)}
    for i in range(n):
        route.update({topics.pose(i): ("pose", i, rd.pose), topics.measurement(i): (
            "meas", i, rd.meas), topics.command(i): ("cmd", i, rd.cmd), topics.telemetry(i): (
            "tel", i, rd.tel), topics.proximity(i): ("prox", i, rd.prox)})
    with AnyReader([Path(bag)], default_typestore=TYPESTORE) as reader:
        for con, _t, raw in reader.messages():
            scan.counts[con.topic] = scan.counts.get(con.topic, 0) + 1
            if con.topic in route:
                scan.take(con.topic, *route[con.topic], bytes(raw), _t)
            elif con.topic == topics.PARAMETER_EVENTS:
                scan.changed += [(_t, *c) for c in
                                 _parameter_changes(reader.deserialize(raw, con.msgtype))]
            elif con.topic == topics.DIAGNOSTICS:
                scan.status(reader.deserialize(raw, con.msgtype))
    scan.drop_after_last_pose()
    return scan.record(n, d)


@dataclass
class _Scan:
    """What :func:`read_run` gathers in one pass over a bag."""

    #: Kind → (iteration, agent) → the first valid value.
    slots: dict[str, dict[tuple[int, int], Any]]
    counts: dict[str, int] = field(default_factory=dict)
    refused: dict[str, int] = field(default_factory=dict)
    events: list[tuple[str, str]] = field(default_factory=list)
    reported: dict[str, int] = field(default_factory=dict)
    #: (log time, node, name, value) of each run-time parameter change.
    changed: list[tuple[int, str, str, Any]] = field(default_factory=list)
    #: Kind ("pose", "cmd") → (iteration, agent) → the bag's log time (ns) of that value.
    times: dict[str, dict[tuple[int, int], int]] = field(default_factory=dict)

    def take(self, topic: str, kind: str, i: int, decode: Any, raw: bytes,
             log_time: int = 0) -> None:
        try:
            k, value = decode(raw)
        except convert.ConversionError:
            self.refused[topic] = self.refused.get(topic, 0) + 1
            return
        if (k, i) not in self.slots[kind]:  # first valid wins
            self.slots[kind][(k, i)] = value
            if kind in ("pose", "cmd"):
                self.times.setdefault(kind, {})[(k, i)] = log_time

    def status(self, msg: Any) -> None:
        """Faults (level ≥ WARN) and the refusal counts nodes report on /diagnostics."""
        for st in msg.status:
            lvl = st.level[0] if isinstance(st.level, (bytes, bytearray)) else st.level
            if int(lvl) >= 1:
                self.events.append((st.name, st.message))
            for kv in st.values:
                if kv.key == "refused" and kv.value.isdigit():
                    self.reported[st.name] = max(self.reported.get(st.name, 0), int(kv.value))

    def drop_after_last_pose(self) -> None:
        """The hub's own poses (nobody else's are recorded) end the run: later stamps are
        bogus, and refused."""
        k_pose = max((k for k, _ in self.slots["pose"]), default=-1)
        for kind in ("meas", "cmd", "tel", "prox", "xs", "fs"):
            late = [key for key in self.slots[kind] if key[0] > k_pose]
            for key in late:
                del self.slots[kind][key]
            if late:
                self.refused[kind] = self.refused.get(kind, 0) + len(late)

    def record(self, n: int, d: int) -> RunRecord:
        """The arrays of the run (NaN where nothing valid was heard)."""
        s = self.slots
        cmds = {key: u for key, (_v, u) in s["cmd"].items()}
        big_k = max(1 + max((k for k, _ in cmds), default=-1),
                    max((k for k, _ in s["pose"]), default=-1))
        x = _filled(s["pose"], (big_k + 1, n, d), big_k)
        y = _filled(s["meas"], (big_k + 1, n), big_k)
        u = _filled(cmds, (big_k, n, d), big_k - 1)
        names = topics.telemetry_names(d)
        telemetry = {name: np.full((big_k, n), np.nan) for name in names}
        for (k, i), vals in s["tel"].items():
            if k < big_k:
                for name in names:
                    telemetry[name][k, i] = vals.get(name, np.nan)
        x_star = _filled({(k, 0): v for (k, _), v in s["xs"].items()}, (big_k + 1, 1, d), big_k)
        f_star = _filled({(k, 0): v for (k, _), v in s["fs"].items()}, (big_k + 1, 1), big_k)
        vel = {key: v for key, (v, _u) in s["cmd"].items()}
        heard = np.zeros(y.shape, bool)
        for k, i in s["meas"]:
            if k <= big_k:
                heard[k, i] = True
        base = set(names)
        inputs = {key: {n: v for n, v in vals.items() if n not in base}
                  for key, vals in s["tel"].items() if len(vals) > len(base)}
        return RunRecord(x, y, u, telemetry, x_star[:, 0], f_star[:, 0], s["prox"], vel,
                         self.counts, self.events, self.refused, self.reported,
                         self.parameter_changes(), heard, inputs, self.times)

    def parameter_changes(self) -> list[ParameterChange]:
        """Each change at the iteration in progress when the hub recorded it."""
        first: dict[int, int] = {}
        for (k, _i), t in self.times.get("pose", {}).items():
            first[k] = min(first.get(k, t), t)
        ks = sorted(first)
        times = np.array([first[k] for k in ks], dtype=np.int64)
        out = []
        for t, node, name, value in self.changed:
            at = int(np.searchsorted(times, t, side="right")) - 1
            out.append(ParameterChange(node, ks[at] if at >= 0 else -1, name, value))
        return out


def _filled(values: dict[tuple[int, int], Any], shape: tuple[int, ...], k_last: int) -> FloatArray:
    """An array of ``shape``, NaN but at the (iteration, agent) of ``values`` up to k_last."""
    out = np.full(shape, np.nan)
    for (k, i), v in values.items():
        if k <= k_last:
            out[k, i] = v
    return out


def scenario_of(bag: Path) -> Scenario:
    """The scenario a bag was recorded from (its ``scenario.yaml`` attachment).

    Raises:
        ScenarioError: If the bag carries no scenario or it is invalid.
    """
    data = read_attachments(Path(bag)).get(SCENARIO_ATTACHMENT)
    if data is None:
        raise ScenarioError(f"bag {str(bag)!r} carries no {SCENARIO_ATTACHMENT} attachment "
                            "(not recorded by zo-hub)")
    return parse(yaml.safe_load(data.decode()), source=f"{bag}:{SCENARIO_ATTACHMENT}")


def load_run(bag: Path) -> tuple[Scenario, RunRecord]:
    """The scenario and the run of a bag made by this project."""
    sc = scenario_of(bag)
    max_step = accepted_step(sc.agent)
    if sc.realtime.step_time is not None:  # the hub checks |v| step_time; u = v · tick here
        max_step *= sc.dt / sc.realtime.step_time
    return sc, read_run(bag, sc.n, sc.dimension, sc.dt, max_step)


def to_result(run: RunRecord, scenario: Scenario, method: str = "paper") -> SimResult:
    """A :class:`SimResult` of the recorded run (ground truth from the scenario's field
    where the bag has none, e.g. the final iteration)."""
    f = scenario.field
    big_k = run.iterations
    ks = range(big_k + 1)
    x_star = np.stack([run.x_star[k] if np.all(np.isfinite(run.x_star[k])) else f.minimiser(k)
                       for k in ks])
    f_star = np.array([run.f_star[k] if np.isfinite(run.f_star[k]) else f.min_value(k)
                       for k in ks])
    error = np.stack([f.value(run.x[k], k) for k in ks]) - f_star[:, None]
    t = run.telemetry
    u = run.u
    if scenario.is_realtime_run:  # an agent's last step holds until its next one
        t = {name: _forward_filled(v) for name, v in t.items()}
        u = _forward_filled(u)
    d = scenario.dimension
    axes = "xyz"[:d]
    g_est = np.stack([t[f"grad_est_{a}"] for a in axes], axis=2)
    g_phi = np.stack([t[f"grad_phi_{a}"] for a in axes], axis=2)
    g_true = np.stack([f.gradient(run.x[k], k) for k in range(big_k)]) if big_k else g_est
    status = np.nan_to_num(t["status"], nan=float(EstimateStatus.INVALID_SELF)).astype(np.int_)
    # Eq. (recursive) relates x_{k+1} to a step taken at x_k; in real time an agent steps
    # on inputs of other ticks and moves between them, so a real-time run is uncertified.
    bound = (np.full_like(error, np.nan) if scenario.is_realtime_run else
             certified_bound(f, run.x, f_star, error, t["alpha_eff"], t["delta_bar"]))
    return SimResult(method, run.x, run.y[:big_k], u, g_est, g_phi, g_true, t["lambda"],
                     t["alpha"], t["alpha_eff"], t["phi"], t["delta"], t["delta_bar"], status,
                     x_star, f_star, error, bound)


def _forward_filled(a: FloatArray) -> FloatArray:
    """``a`` (ticks first) with each NaN entry replaced by the last finite one before it
    along the ticks (NaN before the first)."""
    out = np.array(a, dtype=np.float64)
    for k in range(1, out.shape[0]):
        gap = np.isnan(out[k])
        out[k][gap] = out[k - 1][gap]
    return out
