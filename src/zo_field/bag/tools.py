"""``zo-bag info|recover BAG`` and ``zo-verify BAG``: inspect, salvage and verify bags.

* ``info`` reads any rosbag2 MCAP bag (rosbags ``AnyReader``): duration, topics with types
  and counts; for a bag of this project also iterations, per-agent counts and the faults
  recorded on ``/diagnostics``.
* ``recover`` turns a bag whose recorder was killed (truncated MCAP, no summary, maybe no
  ``metadata.yaml``) into a new, valid bag with every complete message.
* ``verify`` recomputes every agent's command of every iteration from the recorded poses,
  readings and range readings with the core library (:func:`zo_agent.core.step.agent_step`)
  and compares it with the recorded command, exactly (the distributed run and the core are
  bit-identical); on a mismatch it names the agent and the iteration and exits 1.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader

from zo_agent.core.step import AgentParams, agent_step, realtime_params
from zo_field.bag.reader import ParameterChange, RunRecord, load_run
from zo_field.bag.recorder import (
    BAG_FILE,
    SCENARIO_ATTACHMENT,
    RecorderError,
    read_attachments,
    read_metadata,
    recover,
)
from zo_field.world.scenario import Scenario, ScenarioError
from zo_msgs_py import topics
from zo_msgs_py.convert import TYPESTORE
from zo_msgs_py.units import velocity_command

_AGENT_TOPIC = re.compile(r"^/agent_(\d+)/(\w+)$")


def info(bag: Path) -> dict[str, Any]:
    """Facts about a bag (see the module docstring)."""
    bag = Path(bag)
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        conns = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
        start, end = reader.start_time, reader.end_time
        faults: list[str] = []
        if topics.DIAGNOSTICS in conns:
            diag = [c for c in reader.connections if c.topic == topics.DIAGNOSTICS]
            for con, _t, raw in reader.messages(connections=diag):
                msg: Any = reader.deserialize(raw, con.msgtype)
                for st in msg.status:
                    lvl = st.level[0] if isinstance(st.level, (bytes, bytearray)) else st.level
                    if int(lvl) >= 1:
                        faults.append(f"{st.name}: {st.message}")
    per_agent: dict[int, dict[str, int]] = {}
    for name, (_, count) in conns.items():
        m = _AGENT_TOPIC.match(name)
        if m:
            per_agent.setdefault(int(m.group(1)), {})[m.group(2)] = count
    out: dict[str, Any] = {
        "bag": str(bag),
        "duration_s": max(0, end - start) / 1e9 if conns else 0.0,
        "start_ns": start if conns else None,
        "messages": sum(c for _, c in conns.values()),
        "topics": {name: {"type": t, "count": c} for name, (t, c) in sorted(conns.items())},
        "project_bag": SCENARIO_ATTACHMENT in read_attachments(bag),
        "mode": _custom_data(bag).get("mode", "lockstep"),
    }
    if per_agent:
        out["agents"] = {str(i): per_agent[i] for i in sorted(per_agent)}
        cmds = [v.get("cmd_vel", 0) for v in per_agent.values()]
        out["iterations"] = max(cmds) if cmds else 0
        out["faults"] = faults
    return out


def format_info(facts: dict[str, Any]) -> str:
    lines = [f"bag:        {facts['bag']}",
             f"duration:   {facts['duration_s']:.3f} s",
             f"messages:   {facts['messages']}",
             f"mode:       {facts.get('mode', 'lockstep')}"]
    if "iterations" in facts:
        lines.append(f"iterations: {facts['iterations']}")
    lines.append("topics:")
    width = max((len(n) for n in facts["topics"]), default=0)
    for name, t in facts["topics"].items():
        lines.append(f"  {name.ljust(width)}  {t['count']:>8}  {t['type']}")
    if "agents" in facts:
        kinds = sorted({k for v in facts["agents"].values() for k in v})
        lines.append("per agent:  " + "  ".join(kinds))
        for i, v in facts["agents"].items():
            lines.append(f"  agent {i:>3}: " + "  ".join(f"{v.get(k, 0):>{len(k)}}"
                                                      for k in kinds))
        lines.append(f"faults:     {len(facts['faults'])}")
        lines += [f"  {f}" for f in facts["faults"][:50]]
    return "\n".join(lines)


@dataclass(frozen=True)
class Mismatch:
    agent: int
    iteration: int
    detail: str


def verify(bag: Path, tolerance: float = 0.0) -> tuple[int, list[Mismatch]]:
    """Recompute every recorded command; return (commands checked, mismatches).

    Run-time parameter changes recorded on /parameter_events are taken into account: a
    command that does not match the scenario's constants but matches them with the
    agent's changes applied passes, and one that matches neither names the changes.

    A bag the hub closed on an interruption (SIGINT, SIGTERM: ``interrupted`` in its
    metadata) may end inside an iteration: a command of its last iteration can be recorded
    before inputs that were still in flight. Such commands prove nothing either way and are
    left unchecked; anywhere else a command without its inputs is a mismatch.

    Args:
        bag: A bag recorded by zo-hub (it carries its scenario).
        tolerance: Largest accepted absolute difference of the velocity (0: exact).
    """
    sc, run = load_run(bag)
    if sc.is_realtime_run:
        return verify_realtime(sc, run, tolerance)
    form = sc.formation
    checked = 0
    bad: list[Mismatch] = []
    last = max((k for k, _ in run.velocity), default=-1)
    cut_short = _custom_data(bag).get("interrupted") == "true"
    changes = {i: [c for c in run.parameter_changes if c.node == topics.agent_node_fqn(i)]
               for i in range(sc.n)}
    for (k, i), vel in sorted(run.velocity.items()):
        nb = list(form.neighbours[i])
        need = [run.x[k, i], *run.x[k, nb]]
        rel = run.proximity.get((k, i))
        heard = run.y_heard if run.y_heard is not None else ~np.isnan(run.y)
        if rel is None or np.isnan(np.asarray(need)).any() or not heard[k, [i, *nb]].all():
            if cut_short and k == last:
                continue  # the close cut the iteration: unverifiable, not wrong
            bad.append(Mismatch(i, k, "command recorded but its inputs are not all in the bag"))
            continue

        def command(params: AgentParams, k: int = k, i: int = i, nb: list[int] = nb,
                    rel: np.ndarray = rel) -> np.ndarray:
            r = agent_step(run.x[k, i], float(run.y[k, i]), run.x[k, nb], run.y[k, nb],
                           form.displacements(i), rel, params)
            return velocity_command(r.u, sc.dt)

        checked += 1
        want = command(sc.agent)
        diff = float(np.max(np.abs(want - vel)))
        if diff <= tolerance:
            continue
        # A change stamped at iteration j reaches the step of j or of j + 1.
        earlier = [c for c in changes[i] if c.iteration <= k + 1]
        if earlier:
            try:
                changed = with_changes(sc.agent, earlier)
            except (ValueError, TypeError):
                changed = None
            if changed is not None and float(np.max(np.abs(command(changed) - vel))) <= tolerance:
                continue
            named = ", ".join(f"{c.name} = {c.value!r} at iteration {c.iteration}"
                              for c in earlier)
            bad.append(Mismatch(i, k, f"recorded velocity {vel.tolist()} matches neither the "
                                      f"scenario's constants ({want.tolist()}) nor the run-time "
                                      f"parameter changes found on /parameter_events: {named}"))
            continue
        bad.append(Mismatch(i, k, f"recorded velocity {vel.tolist()} but the core gives "
                                  f"{want.tolist()} (difference {diff:.3g})"))
    return checked, bad


def verify_realtime(sc: Scenario, run: RunRecord,
                    tolerance: float = 0.0) -> tuple[int, list[Mismatch]]:
    """Recompute every command of a real-time bag from the inputs its telemetry names.

    Each step records the tick of the own pose and reading, of the range reading and of
    each neighbour's pose and reading it used (−1: left out). The command is recomputed from
    the recorded messages of those ticks with the scenario's constants (run-time parameter
    changes are not replayed here: each is named if a command does not match). What this
    proves: every command is the core's function of messages that were on the wire. What it
    cannot: when each message arrived (the bag's receive times are the hub's, not the
    agent's), that a neighbour left out was really stale, or that the hub integrated the
    velocities between ticks as it should (the poses show where it put the agents).
    """
    form = sc.formation
    bad: list[Mismatch] = []
    checked = 0
    heard = run.y_heard if run.y_heard is not None else ~np.isnan(run.y)
    for (k, i), vel in sorted(run.velocity.items()):
        stamps = run.inputs.get((k, i))
        if stamps is None:
            bad.append(Mismatch(i, k, "command recorded without the telemetry that names "
                                      "its inputs"))
            continue
        nb = list(form.neighbours[i])
        s_self, s_prox = int(stamps["input_self"]), int(stamps["input_proximity"])
        s_nb = [int(stamps.get(topics.input_name(j), topics.INPUT_LEFT_OUT)) for j in nb]
        rel = run.proximity.get((s_prox, i))
        x_nb = np.full((len(nb), sc.dimension), np.nan)
        y_nb = np.full(len(nb), np.nan)
        missing = rel is None or not heard[s_self, i] or np.isnan(run.x[s_self, i]).any()
        for slot, (j, s) in enumerate(zip(nb, s_nb, strict=True)):
            if s != topics.INPUT_LEFT_OUT:
                missing |= bool(not heard[s, j] or np.isnan(run.x[s, j]).any())
                x_nb[slot], y_nb[slot] = run.x[s, j], run.y[s, j]
        if missing or rel is None:
            bad.append(Mismatch(i, k, "command recorded but an input it names is not in "
                                      "the bag"))
            continue
        r = agent_step(run.x[s_self, i], float(run.y[s_self, i]), x_nb, y_nb,
                       form.displacements(i), rel, realtime_params(sc.agent))
        want = velocity_command(r.u, stamps["step_period"])
        checked += 1
        diff = float(np.max(np.abs(want - vel)))
        if diff > tolerance:
            changes = [c for c in run.parameter_changes if c.node == topics.agent_node_fqn(i)]
            named = (" (run-time parameter changes of this agent, not replayed: "
                     + ", ".join(f"{c.name} = {c.value!r}" for c in changes) + ")"
                     if changes else "")
            bad.append(Mismatch(i, k, f"recorded velocity {vel.tolist()} but the core gives "
                                      f"{want.tolist()} from the inputs of ticks self "
                                      f"{s_self}, range {s_prox}, neighbours {s_nb} "
                                      f"(difference {diff:.3g}){named}"))
    return checked, bad


def _custom_data(bag: Path) -> dict[str, str]:
    """The ``custom_data`` of a bag's metadata.yaml (empty when it has none)."""
    return dict(read_metadata(bag).get("custom_data") or {})


def with_changes(params: AgentParams, changes: list[ParameterChange]) -> AgentParams:
    """``params`` with run-time parameter changes applied, in order (the names of
    :data:`zo_agent.core.params.PARAMETERS`). Other parameters (timeouts) do not change the
    step."""
    values: dict[str, object] = dict(params.values())
    for c in changes:
        if c.name in values:
            values[c.name] = c.value
    return AgentParams.from_values(values)


def main(argv: list[str] | None = None) -> int:
    """``zo-bag info BAG [--json]`` | ``zo-bag recover BAG [--out DST]``."""
    p = argparse.ArgumentParser(prog="zo-bag", description="Inspect or salvage a bag.")
    sub = p.add_subparsers(dest="cmd", required=True)
    pi = sub.add_parser("info", help="duration, topics, counts, per-agent counts, faults")
    pi.add_argument("bag", type=Path)
    pi.add_argument("--json", action="store_true")
    pr = sub.add_parser("recover", help="salvage a bag whose recorder was killed")
    pr.add_argument("bag", type=Path)
    pr.add_argument("--out", type=Path, default=None, help="new bag folder (default BAG-recovered)")
    args = p.parse_args(argv)
    bag: Path = args.bag
    if bag.is_file() and bag.suffix == ".mcap":
        bag = bag.parent
    if args.cmd == "info":
        try:
            facts = info(bag)
        except Exception as exc:
            print(f"zo-bag: cannot read {str(bag)!r}: {exc}", file=sys.stderr)
            return 2
        print(json.dumps(facts, indent=2) if args.json else format_info(facts))
        return 0
    out = args.out or bag.with_name(bag.name + "-recovered")
    try:
        got = recover(bag, out)
    except RecorderError as exc:
        print(f"zo-bag: {exc}", file=sys.stderr)
        return 2
    state = "truncated" if got.truncated else "complete"
    print(f"zo-bag: {state} input; kept {got.messages} messages in {out}")
    for name, n in sorted(got.topics.items()):
        print(f"  {name}  {n}")
    return 0


def verify_main(argv: list[str] | None = None) -> int:
    """``zo-verify BAG [--tolerance T]``: exit 0 if every command matches, 1 otherwise."""
    p = argparse.ArgumentParser(prog="zo-verify",
                                description="Recompute every recorded command with the core.")
    p.add_argument("bag", type=Path)
    p.add_argument("--tolerance", type=float, default=0.0,
                   help="largest accepted velocity difference (default 0: bit-exact)")
    args = p.parse_args(argv)
    if not (args.tolerance >= 0):
        print(f"zo-verify: --tolerance must be ≥ 0, got {args.tolerance}", file=sys.stderr)
        return 2
    if not (Path(args.bag) / BAG_FILE).exists():
        print(f"zo-verify: no {BAG_FILE} in {str(args.bag)!r}", file=sys.stderr)
        return 2
    try:
        checked, bad = verify(args.bag, args.tolerance)
    except ScenarioError as exc:
        print(f"zo-verify: {exc}", file=sys.stderr)
        return 2
    for m in bad[:20]:
        print(f"zo-verify: MISMATCH agent {m.agent}, iteration {m.iteration}: {m.detail}")
    if bad:
        print(f"zo-verify: {len(bad)} of {checked + len(bad)} commands do not match")
        return 1
    print(f"zo-verify: all {checked} commands match the core library")
    if _custom_data(args.bag).get("mode") == "realtime":
        print(f"zo-verify: {REALTIME_CAVEAT}")
    return 0


#: What verifying a real-time bag shows, and what it cannot.
REALTIME_CAVEAT = ("real-time bag: each command is the core's function of the recorded "
                   "messages its telemetry names; not shown: when each message reached its "
                   "agent, that a neighbour left out was stale, or how the hub moved the "
                   "agents between ticks")


if __name__ == "__main__":
    sys.exit(main())
