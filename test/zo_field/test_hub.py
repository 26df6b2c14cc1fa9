"""The hub's command validation and absent-agent logic, on a real HubNode (no peers)."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message

from zo_field.ros.hub import HubNode
from zo_field.world import scenario
from zo_msgs_py import convert, runtime, topics
from zo_msgs_py.status import (
    FIELD_SILENT_AFTER,
    SILENT_AFTER,
    START_GRACE,
    UNFED_AFTER,
    read_status,
)

SC = scenario.load(scenario.builtin("default"))
DT_NS = convert.dt_nanoseconds(SC.dt)


def _hubs(tmp_path: Path, catch_up: bool, gate: Path | None = None) -> Iterator[HubNode]:
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=231 - os.getpid() % 10)
    node = HubNode(context=ctx, parameter_overrides=[
        Parameter("scenario", value=str(scenario.builtin("default"))),
        Parameter("bag", value=str(tmp_path / "bag")),
        Parameter("status_file", value=str(tmp_path / "status.jsonl")),
        Parameter("catch_up", value=catch_up),
        Parameter("start_gate", value=str(gate or ""))])
    yield node
    node.close()
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)


@pytest.fixture
def waiting_hub(tmp_path: Path) -> Iterator[HubNode]:
    """A hub before iteration 0, its status channel in ``tmp_path/status.jsonl``."""
    yield from _hubs(tmp_path, catch_up=False)


@pytest.fixture
def hub(waiting_hub: HubNode) -> HubNode:
    waiting_hub.t_start = time.monotonic()  # as if every node were ready (maybe_start)
    waiting_hub.publish_iteration(0)
    return waiting_hub


@pytest.fixture
def gated_hub(tmp_path: Path) -> Iterator[HubNode]:
    """A hub before iteration 0 with the start gate ``tmp_path/gate`` (``zo-launch
    --settle``), not made yet."""
    yield from _hubs(tmp_path, catch_up=False, gate=tmp_path / "gate")


@pytest.fixture
def catch_up_hub(tmp_path: Path) -> Iterator[HubNode]:
    """A hub in iteration 0 of a run with catch-up (``zo-launch --catch-up``)."""
    for node in _hubs(tmp_path, catch_up=True):
        node.t_start = time.monotonic()
        node.publish_iteration(0)
        yield node


def _cmd(u: list[float], k: int) -> bytes:
    return convert.encode_command(np.array(u), k, SC.dt, DT_NS)


def test_commands_advance_the_iteration_and_duplicates_are_ignored(hub: HubNode) -> None:
    x0 = hub.lockstep.x.copy()
    for i in range(SC.n - 1):
        hub.on_command(i, _cmd([0.1, 0.0], 0), 0)
        hub.on_command(i, _cmd([0.3, 0.0], 0), 0)  # duplicate: ignored
    assert hub.lockstep.k == 0
    hub.on_command(SC.n - 1, _cmd([0.1, 0.0], 0), 0)
    assert hub.lockstep.k == 1
    np.testing.assert_allclose(hub.lockstep.x - x0, [[0.1, 0.0]] * SC.n, rtol=1e-12)
    hub.on_command(0, _cmd([0.2, 0.0], 0), 0)  # stale
    assert not hub.lockstep.have[0]


@pytest.mark.parametrize("u", [[math.nan, 0.0], [math.inf, 0.0], [50.0, 0.0]])
def test_non_finite_or_absurd_commands_are_refused_and_the_valid_one_used(hub: HubNode,
                                                                          u: list[float]) -> None:
    x0 = hub.lockstep.x.copy()
    hub.on_command(2, _cmd(u, 0), 0)  # a forged command first: refused, not heard
    assert hub.refused == 1 and not hub.lockstep.have[2]
    for i in range(SC.n):
        if i != 2:
            hub.on_command(i, _cmd([0.1, 0.0], 0), 0)
    assert hub.lockstep.k == 0  # still waiting for agent 2's valid command
    hub.on_command(2, _cmd([0.0, 0.2], 0), 0)
    assert hub.lockstep.k == 1
    np.testing.assert_allclose(hub.lockstep.x[2] - x0[2], [0.0, 0.2], rtol=1e-12)
    assert np.all(np.isfinite(hub.lockstep.x))


def test_a_refused_command_and_then_silence_holds_the_agent(hub: HubNode) -> None:
    hub.set_parameters([Parameter("command_timeout", value=0.01)])
    x0 = hub.lockstep.x.copy()
    hub.on_command(2, _cmd([math.nan, 0.0], 0), 0)
    hub.on_command(2, _cmd([0.1, 0.0], 10**9), 0)  # beyond the run: never the current one
    for i in range(SC.n):
        if i != 2:
            hub.on_command(i, _cmd([0.1, 0.0], 0), 0)
    hub.lockstep.sent_at -= 1.0
    hub.on_timer()
    assert hub.lockstep.k == 1 and hub.lockstep.absent == {2} and hub.refused == 1
    np.testing.assert_array_equal(hub.lockstep.x[2], x0[2])  # held in place


def test_silent_agent_becomes_absent_then_rejoins(hub: HubNode) -> None:
    hub.set_parameters([Parameter("command_timeout", value=0.01)])
    for i in range(SC.n):
        if i != 4:
            hub.on_command(i, _cmd([0.0, 0.1], 0), 0)
    hub.lockstep.sent_at -= 1.0
    hub.on_timer()  # timeout: agent 4 absent, iteration 1 starts
    assert hub.lockstep.k == 1 and hub.lockstep.absent == {4} and hub.lockstep.held == 1
    for i in range(SC.n):
        if i != 4:
            hub.on_command(i, _cmd([0.0, 0.1], 1), 0)
    assert hub.lockstep.k == 2  # no waiting for the absent agent
    hub.on_command(4, _cmd([0.0, 0.1], 1), 0)  # late, but alive: present again
    assert hub.lockstep.absent == set()
    for i in range(SC.n):
        hub.on_command(i, _cmd([0.0, 0.1], 2), 0)
    assert hub.lockstep.k == 3


def test_when_every_agent_is_absent_it_is_said_once_not_every_iteration(
        hub: HubNode, monkeypatch: pytest.MonkeyPatch) -> None:
    said: list[str] = []
    monkeypatch.setattr(hub, "report", lambda level, message, values: said.append(message))
    hub.set_parameters([Parameter("command_timeout", value=0.01)])
    for k in range(3):  # nobody answers: each iteration still waits the timeout
        hub.lockstep.sent_at -= 1.0
        hub.on_timer()
        assert hub.lockstep.k == k + 1
    assert said == [f"iteration 0: no command from agents {list(range(SC.n))} within 0.01 s; "
                    "held in place until they are heard again",
                    "iteration 0: every agent is absent; each iteration now takes 0.01 s with "
                    "all held until one is heard again"]
    hub.on_command(3, _cmd([0.0, 0.1], 3), 0)  # one is back: iteration 3 is complete
    assert hub.lockstep.k == 4
    hub.lockstep.sent_at -= 1.0
    hub.on_timer()  # and all are gone again: said again
    assert said[2:] == ["agent 3 is back at iteration 3",
                        "iteration 4: no command from agents [3] within 0.01 s; held in place "
                        "until they are heard again",
                        "iteration 4: every agent is absent; each iteration now takes 0.01 s "
                        "with all held until one is heard again"]


def _ground_truth(k: int) -> bytes:
    return convert.encode_point(np.zeros(SC.dimension), k, DT_NS)


def test_a_field_that_answers_nothing_is_said_silent_once_until_heard_again(
        hub: HubNode, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    said: list[tuple[str, str]] = []
    monkeypatch.setattr(hub, "report", lambda level, message, values: said.append(
        (values["event"], message)))
    hub.on_minimiser(_ground_truth(0), 0)  # the field answered iteration 0
    for i in range(SC.n):
        hub.on_command(i, _cmd([0.0, 0.1], 0), 0)
    assert hub.lockstep.k == 1
    now = time.monotonic()
    hub.check_field(now + FIELD_SILENT_AFTER + 5)  # answered long ago, but not iteration 1
    hub.check_field(now + FIELD_SILENT_AFTER + 6)  # said once
    assert said == [("field_silent", "iteration 1: the field has not answered its poses (no "
                     f"ground truth for {FIELD_SILENT_AFTER + 5:.0f} s); no agent has its "
                     "reading, so every agent is held until the field answers again")]
    statuses = [e for e in read_status(tmp_path / "status.jsonl")
                if e["event"] == "field_silent"]
    assert [(e["k"], e["seconds"] >= FIELD_SILENT_AFTER) for e in statuses] == [(1, True)]
    # Meanwhile every agent is held after the command timeout, and becomes absent.
    hub.set_parameters([Parameter("command_timeout", value=0.01)])
    hub.lockstep.sent_at -= 1.0
    hub.check_silent(time.monotonic())
    assert hub.lockstep.k == 2 and hub.lockstep.absent == set(range(SC.n))
    hub.on_minimiser(_ground_truth(1), 0)  # a new field answers (late, but it answers)
    hub.on_minimiser(_ground_truth(2), 0)
    assert said[-1] == ("field_back", "iteration 2: the field answers again; every agent is "
                        "waited for again")
    assert [e for e, _ in said] == ["field_silent", "absent", "all_absent", "field_back"]
    # Every agent is waited for again: the first command does not complete the iteration.
    assert hub.lockstep.absent == set()
    hub.on_command(3, _cmd([0.0, 0.1], 2), 0)
    assert hub.lockstep.k == 2
    hub.check_field(time.monotonic() + FIELD_SILENT_AFTER + 5)  # it has answered iteration 2
    for i in range(SC.n):
        hub.on_command(i, _cmd([0.0, 0.1], 2), 0)
    assert hub.lockstep.k == 3 and len(said) == 4
    hub.check_field(time.monotonic() + FIELD_SILENT_AFTER - 1)  # not silent for long enough
    assert len(said) == 4
    hub.check_field(time.monotonic() + FIELD_SILENT_AFTER + 1)  # silent again: said again
    assert [e for e, _ in said[4:]] == ["field_silent"]


def test_a_long_iteration_0_does_not_make_the_field_silent_in_iteration_1(
        hub: HubNode, monkeypatch: pytest.MonkeyPatch) -> None:
    """The field answered iteration 0 at once, then the hub waited a minute for an unfed
    agent: the field is asked again only when iteration 1 begins, and counts from there."""
    said: list[str] = []
    monkeypatch.setattr(hub, "report", lambda level, message, values: said.append(
        values["event"]))
    hub.on_minimiser(_ground_truth(0), 0)
    hub.field_heard_at -= 2 * FIELD_SILENT_AFTER  # answered long ago: a long iteration 0
    hub.t_start -= 2 * FIELD_SILENT_AFTER
    for i in range(SC.n):
        hub.on_command(i, _cmd([0.0, 0.1], 0), 0)
    assert hub.lockstep.k == 1
    now = time.monotonic()
    hub.check_field(now + 1.0)
    assert said == []
    hub.check_field(now + FIELD_SILENT_AFTER + 1.0)  # iteration 1 itself unanswered for long
    assert said == ["field_silent"]


def test_a_field_that_answers_each_iteration_is_never_said_silent(
        hub: HubNode, monkeypatch: pytest.MonkeyPatch) -> None:
    said: list[str] = []
    monkeypatch.setattr(hub, "report", lambda level, message, values: said.append(
        values["event"]))
    hub.on_minimiser(_ground_truth(0), 0)
    # However long the hub then waits for the agents' commands (a long command_timeout).
    hub.check_field(time.monotonic() + 10 * FIELD_SILENT_AFTER)
    assert said == []


def test_run_time_parameters_are_validated(hub: HubNode) -> None:
    res = hub.set_parameters([Parameter("marker_every", value=0)])[0]
    assert not res.successful and "marker_every" in res.reason and "0" in res.reason
    res = hub.set_parameters([Parameter("scenario", value="x")])[0]
    assert not res.successful


def _statuses(hub: HubNode, names: list[str], message: str = runtime.READY) -> None:
    arr = DiagnosticArray(status=[DiagnosticStatus(name=n, message=message) for n in names])
    hub.on_diagnostics(serialize_message(arr), 0)


def test_the_hub_names_silent_nodes_and_starts_only_on_fresh_readiness(
        waiting_hub: HubNode, tmp_path: Path) -> None:
    hub = waiting_hub
    hub.ready.missing = lambda: []  # type: ignore[method-assign]  # its own endpoints: no peers here
    names = sorted(hub.expected)
    _statuses(hub, names[1:])
    now = time.monotonic()
    assert hub.silent(now) == [names[0]]  # never heard
    _statuses(hub, names[:1])
    hub.heard_at[names[1]] -= SILENT_AFTER + 1.0  # ready, but not heard since
    now = time.monotonic() + 3.0  # past the period of the waiting status
    hub.maybe_start(now)
    assert hub.lockstep.k < 0  # every node said ready, but one has gone silent
    waiting = read_status(tmp_path / "status.jsonl")[-1]
    assert waiting["event"] == "waiting" and waiting["silent"] == [names[1]]
    assert waiting["unready"] == []  # each has said ready once
    assert f"{names[1]} (silent for " in waiting["waiting_for"]
    assert "s; last: ready)" in waiting["waiting_for"]
    _statuses(hub, names[1:2])  # heard again
    hub.maybe_start(time.monotonic())
    assert hub.lockstep.k == 0
    assert read_status(tmp_path / "status.jsonl")[-1]["event"] == "started"


def test_with_a_start_gate_iteration_0_waits_for_it_once_every_node_is_ready(
        gated_hub: HubNode, tmp_path: Path) -> None:
    hub = gated_hub
    hub.ready.missing = lambda: []  # type: ignore[method-assign]  # its own endpoints: no peers here
    names = sorted(hub.expected)
    _statuses(hub, names[1:])
    hub.maybe_start(time.monotonic())
    assert hub.lockstep.k < 0
    assert not (tmp_path / "status.jsonl").exists() or all(
        e["event"] != "ready" for e in read_status(tmp_path / "status.jsonl"))
    _statuses(hub, names[:1])  # every node ready: "ready", once, and still no iteration 0
    for dt in (0.0, 1.0, 3.0):  # 3 s: past the period of the waiting status
        hub.maybe_start(time.monotonic() + dt)
    assert hub.lockstep.k < 0
    events = read_status(tmp_path / "status.jsonl")
    assert [e["event"] for e in events].count("ready") == 1
    ready = next(e for e in events if e["event"] == "ready")
    assert ready["nodes"] == len(names)
    # It goes on saying what it waits for, so the launcher does not take it for stalled.
    waiting = events[-1]
    assert waiting["event"] == "waiting" and waiting["unready"] == [] and not waiting["silent"]
    assert f"the start gate {tmp_path / 'gate'}" in waiting["waiting_for"]
    (tmp_path / "gate").touch()
    hub.maybe_start(time.monotonic())
    assert hub.lockstep.k == 0
    assert read_status(tmp_path / "status.jsonl")[-1]["event"] == "started"


def test_an_agent_alive_but_unfed_in_iteration_0_is_named_and_waited_for(
        catch_up_hub: HubNode, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Iteration 0: an agent that still says its start-up status is not held after the
    command timeout; after UNFED_AFTER s it is named unfed (status and /diagnostics) and
    waited for up to START_GRACE s, even when its statuses stop meanwhile (the launcher
    replaces its process). A silent one is held as in any other iteration."""
    hub = catch_up_hub
    said: list[str] = []
    monkeypatch.setattr(hub, "report", lambda level, message, values: said.append(message))
    hub.set_parameters([Parameter("command_timeout", value=0.01)])
    for i in range(SC.n):
        if i not in (2, 5):
            hub.on_command(i, _cmd([0.1, 0.0], 0), 0)
    hub.lockstep.sent_at -= 0.5  # half a second into iteration 0
    t0 = hub.lockstep.sent_at
    _statuses(hub, [topics.agent_node_fqn(2)], "ready")  # alive; agent 5 is not heard
    hub.check_silent(time.monotonic())  # past the command timeout
    assert hub.lockstep.k == 0 and hub.lockstep.absent == {5}  # 2 is still waited for
    assert said[-1].startswith("iteration 0: no command from agents [5]")
    _statuses(hub, [topics.agent_node_fqn(2)], "ready")
    hub.check_silent(hub.heard_at[topics.agent_node_fqn(2)] + 0.5)
    assert hub.lockstep.k == 0 and not [e for e in read_status(tmp_path / "status.jsonl")
                                        if e["event"] == "unfed"]  # not yet UNFED_AFTER
    hub.lockstep.sent_at = t0 = time.monotonic() - UNFED_AFTER
    _statuses(hub, [topics.agent_node_fqn(2)], "ready")
    hub.check_silent(time.monotonic())
    unfed = [e for e in read_status(tmp_path / "status.jsonl") if e["event"] == "unfed"]
    assert [e["nodes"] for e in unfed] == [[topics.agent_node_fqn(2)]]
    assert "agents [2] sent no command within" in said[-1]
    hub.check_silent(t0 + START_GRACE - 1.0)  # its statuses stopped: still waited for
    assert hub.lockstep.k == 0 and len(said) == 2
    # ... and still named on the status channel (for the launcher, which replaces a
    # replacement that stays unfed), though said on /diagnostics once.
    unfed = [e for e in read_status(tmp_path / "status.jsonl") if e["event"] == "unfed"]
    assert [e["nodes"] for e in unfed] == [[topics.agent_node_fqn(2)]] * 2
    hub.check_silent(t0 + START_GRACE - 0.5)  # not again within UNFED_AFTER
    assert len([e for e in read_status(tmp_path / "status.jsonl") if e["event"] == "unfed"]) == 2
    hub.check_silent(t0 + START_GRACE + 0.1)  # the grace is over: held
    assert hub.lockstep.k == 1 and hub.lockstep.absent == {2, 5}
    assert said[-1].startswith("iteration 0: no command from agents [2]")


def test_an_unfed_agent_heard_in_time_completes_iteration_0(catch_up_hub: HubNode) -> None:
    hub = catch_up_hub
    hub.set_parameters([Parameter("command_timeout", value=0.01)])
    for i in range(1, SC.n):
        hub.on_command(i, _cmd([0.1, 0.0], 0), 0)
    hub.lockstep.sent_at = time.monotonic() - UNFED_AFTER - 1.0
    _statuses(hub, [topics.agent_node_fqn(0)], "ready")
    hub.check_silent(time.monotonic())
    assert hub.lockstep.k == 0 and hub.unfed == {0}
    hub.on_command(0, _cmd([0.1, 0.0], 0), 0)  # the replacement, caught up
    assert hub.lockstep.k == 1 and hub.lockstep.held == 0
    hub.check_silent(time.monotonic())  # iteration 1: nobody spared any more
    assert hub.check_unfed(time.monotonic()) == set()


def test_the_unfed_status_names_only_those_still_without_a_command(
        catch_up_hub: HubNode, tmp_path: Path) -> None:
    hub = catch_up_hub
    hub.set_parameters([Parameter("command_timeout", value=0.01)])
    for i in range(2, SC.n):
        hub.on_command(i, _cmd([0.1, 0.0], 0), 0)
    hub.lockstep.sent_at = time.monotonic() - UNFED_AFTER - 1.0
    _statuses(hub, [topics.agent_node_fqn(0), topics.agent_node_fqn(1)], "ready")
    hub.check_silent(time.monotonic())
    hub.on_command(1, _cmd([0.1, 0.0], 0), 0)  # agent 1's replacement caught up
    hub.check_silent(time.monotonic())
    assert hub.lockstep.k == 0
    unfed = [e["nodes"] for e in read_status(tmp_path / "status.jsonl") if e["event"] == "unfed"]
    assert unfed == [[topics.agent_node_fqn(0), topics.agent_node_fqn(1)],
                     [topics.agent_node_fqn(0)]]


def test_without_catch_up_an_alive_agent_is_held_after_the_command_timeout(
        hub: HubNode, tmp_path: Path) -> None:
    hub.set_parameters([Parameter("command_timeout", value=0.01)])
    for i in range(1, SC.n):
        hub.on_command(i, _cmd([0.1, 0.0], 0), 0)
    hub.lockstep.sent_at = time.monotonic() - UNFED_AFTER - 1.0
    _statuses(hub, [topics.agent_node_fqn(0)], "ready")  # alive, yet not waited for
    hub.check_silent(time.monotonic())
    assert hub.lockstep.k == 1 and hub.lockstep.absent == {0}
    assert not [e for e in read_status(tmp_path / "status.jsonl") if e["event"] == "unfed"]
