"""A recorded run read back from its bag into arrays (rosbags ``AnyReader``, Jazzy types).

Messages are placed by iteration k = stamp / dt, so the arrays do not depend on the order
in which they were received. :func:`to_result` turns a run into a
:class:`zo_field.sim.SimResult`, so that the simulator's metrics and figures apply to it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml
from rosbags.highlevel import AnyReader

from zo_agent.estimator import EstimateStatus
from zo_agent.step import displacement
from zo_field.recorder import SCENARIO_ATTACHMENT, read_attachments
from zo_field.scenario import Scenario, ScenarioError, parse
from zo_field.sim import SimResult, certified_bound
from zo_msgs_py import topics
from zo_msgs_py.convert import TYPESTORE

FloatArray = npt.NDArray[np.float64]


@dataclass
class RunRecord:
    """What a bag holds, by iteration. K = number of iterations with commands.

    Attributes:
        x: Poses, (K + 1, n, d), NaN where missing.
        y: Measurements, (K + 1, n).
        u: Commands as displacements (linear · dt), (K, n, d).
        telemetry: name → (K, n) array (see :func:`zo_msgs_py.topics.telemetry_names`).
        x_star: Ground-truth minimiser, (K + 1, d).
        f_star: Ground-truth minimum, (K + 1,).
        proximity: (k, i) → range reading, (s, d) relative positions.
        velocity: (k, i) → the recorded command's linear velocity, (d,).
        counts: Messages per topic.
        events: Diagnostic statuses of level WARN or above: (name, message).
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

    @property
    def iterations(self) -> int:
        return int(self.u.shape[0])


def _k(stamp: Any, dt_ns: int) -> int:
    total = stamp.sec * 1_000_000_000 + stamp.nanosec
    return round(total / dt_ns)


def read_run(bag: Path, n: int, d: int, dt: float) -> RunRecord:
    """Read a bag recorded by the hub.

    Args:
        bag: The bag folder.
        n: Number of agents.
        d: Dimension.
        dt: Seconds per iteration (as in the scenario).
    """
    dt_ns = round(dt * 1e9)
    poses: dict[tuple[int, int], FloatArray] = {}
    meas: dict[tuple[int, int], float] = {}
    cmds: dict[tuple[int, int], FloatArray] = {}
    tel: dict[tuple[int, int], dict[str, float]] = {}
    xs: dict[int, FloatArray] = {}
    fs: dict[int, float] = {}
    counts: dict[str, int] = {}
    events: list[tuple[str, str]] = []
    prox: dict[tuple[int, int], FloatArray] = {}
    vel: dict[tuple[int, int], FloatArray] = {}
    agent_of = {}
    for i in range(n):
        for kind, name in (("pose", topics.pose(i)), ("meas", topics.measurement(i)),
                           ("cmd", topics.command(i)), ("tel", topics.telemetry(i)),
                           ("prox", topics.proximity(i))):
            agent_of[name] = (kind, i)
    with AnyReader([Path(bag)], default_typestore=TYPESTORE) as reader:
        for con, _t, raw in reader.messages():
            counts[con.topic] = counts.get(con.topic, 0) + 1
            msg: Any = reader.deserialize(raw, con.msgtype)
            if con.topic in agent_of:
                kind, i = agent_of[con.topic]
                k = _k(msg.header.stamp, dt_ns)
                if kind == "pose":
                    p = msg.point
                    poses[(k, i)] = np.array((p.x, p.y, p.z)[:d])
                elif kind == "meas":
                    meas[(k, i)] = float(msg.temperature)
                elif kind == "cmd":
                    v = msg.twist.linear
                    vel[(k, i)] = np.array((v.x, v.y, v.z)[:d])
                    cmds[(k, i)] = displacement(vel[(k, i)], dt)
                elif kind == "prox":
                    prox[(k, i)] = np.array([(p.position.x, p.position.y, p.position.z)[:d]
                                             for p in msg.poses]).reshape(-1, d)
                else:
                    tel[(k, i)] = dict(zip(msg.name, msg.position, strict=True))
            elif con.topic == topics.FIELD_MINIMISER:
                p = msg.point
                xs[_k(msg.header.stamp, dt_ns)] = np.array((p.x, p.y, p.z)[:d])
            elif con.topic == topics.FIELD_MIN_VALUE:
                fs[_k(msg.header.stamp, dt_ns)] = float(msg.temperature)
            elif con.topic == topics.DIAGNOSTICS:
                for st in msg.status:
                    lvl = st.level[0] if isinstance(st.level, (bytes, bytearray)) else st.level
                    if int(lvl) >= 1:
                        events.append((st.name, st.message))
    k_cmd = 1 + max((k for k, _ in cmds), default=-1)
    k_pose = max((k for k, _ in poses), default=-1)
    big_k = max(k_cmd, k_pose)
    x = np.full((big_k + 1, n, d), np.nan)
    for (k, i), v in poses.items():
        x[k, i] = v
    y = np.full((big_k + 1, n), np.nan)
    for (k, i), v in meas.items():
        if k <= big_k:
            y[k, i] = v
    u = np.full((big_k, n, d), np.nan)
    for (k, i), v in cmds.items():
        if k < big_k:
            u[k, i] = v
    names = topics.telemetry_names(d)
    telemetry = {name: np.full((big_k, n), np.nan) for name in names}
    for (k, i), vals in tel.items():
        if k < big_k:
            for name in names:
                telemetry[name][k, i] = vals.get(name, np.nan)
    x_star = np.full((big_k + 1, d), np.nan)
    f_star = np.full(big_k + 1, np.nan)
    for k, v in xs.items():
        if k <= big_k:
            x_star[k] = v
    for k, fv in fs.items():
        if k <= big_k:
            f_star[k] = fv
    return RunRecord(x, y, u, telemetry, x_star, f_star, prox, vel, counts, events)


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
    return sc, read_run(bag, sc.n, sc.dimension, sc.dt)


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
    d = scenario.dimension
    axes = "xyz"[:d]
    g_est = np.stack([t[f"grad_est_{a}"] for a in axes], axis=2)
    g_phi = np.stack([t[f"grad_phi_{a}"] for a in axes], axis=2)
    g_true = np.stack([f.gradient(run.x[k], k) for k in range(big_k)]) if big_k else g_est
    status = np.nan_to_num(t["status"], nan=float(EstimateStatus.INVALID_SELF)).astype(np.int_)
    bound = certified_bound(f, run.x, f_star, error, t["alpha_eff"], t["delta_bar"])
    return SimResult(method, run.x, run.y[:big_k], run.u, g_est, g_phi, g_true, t["lambda"],
                     t["alpha"], t["alpha_eff"], t["phi"], t["delta"], t["delta_bar"], status,
                     x_star, f_star, error, bound)
