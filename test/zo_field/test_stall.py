"""Which nodes the launcher restarts in start-up, from the hub's "waiting" statuses."""

from __future__ import annotations

import os

from hypothesis import given
from hypothesis import strategies as st

from zo_field.launch.stall import (
    CATCH_UP_RETRY,
    MAX_CATCH_UPS,
    STALL_AFTER,
    StallWatch,
    beyond_replacement,
    catch_up_again,
    catch_up_restarts,
    idle,
    most_restarted,
    process_cpu,
)

NODES = frozenset({"/field", "/agent_0/agent", "/agent_1/agent", "/agent_2/agent"})


def _watch(statuses: list[tuple[float, set[str]]]) -> StallWatch:
    w = StallWatch(NODES)
    for t, silent in statuses:
        w.observe(t, silent)
    return w


def test_a_node_silent_while_the_others_were_heard_stalls_after_the_delay() -> None:
    w = _watch([(0.0, set(NODES)), (2.0, {"/agent_1/agent"}), (4.0, {"/agent_1/agent"})])
    assert w.stalled(11.9) == set()  # heard the others at 2 s: 10 s from then
    assert w.stalled(12.0) == {"/agent_1/agent"}


def test_a_start_that_keeps_moving_restarts_nobody() -> None:
    """63 cold interpreters: the hub hears a few more nodes every status."""
    silent = sorted(NODES)
    w = StallWatch(NODES)
    t = 0.0
    while len(silent) > 1:
        w.observe(t, silent)
        assert w.stalled(t) == set()
        t += 0.9 * STALL_AFTER
        silent = silent[1:]
    w.observe(t, silent)
    assert w.stalled(t + STALL_AFTER - 0.1) == set()
    assert w.stalled(t + STALL_AFTER) == set(silent)  # the last one, once nothing moves


def test_nobody_is_restarted_while_the_hub_hears_no_node_at_all() -> None:
    w = _watch([(0.0, set(NODES)), (30.0, set(NODES))])
    assert w.stalled(60.0) == set()


def test_many_silent_nodes_are_not_restarted_the_fault_is_elsewhere() -> None:
    """62 nodes (61 agents and the field): up to 6 silent ones are restarted, 7 are not."""
    nodes = frozenset({"/field", *(f"/agent_{i}/agent" for i in range(61))})
    assert most_restarted(len(nodes)) == 6 and most_restarted(8) == 2
    for silent, restarted in ((6, True), (7, False)):
        names = set(sorted(nodes)[:silent])
        w = StallWatch(nodes)
        w.observe(0.0, nodes)
        w.observe(2.0, names)
        assert w.stalled(12.0) == (names if restarted else set())


def test_a_node_that_falls_silent_counts_from_then_and_a_heard_one_is_forgotten() -> None:
    w = _watch([(0.0, {"/agent_0/agent", "/agent_2/agent"}), (3.0, {"/agent_2/agent"}),
                (8.0, {"/agent_2/agent", "/field"})])  # the field went quiet at 8 s
    assert w.stalled(13.0) == {"/agent_2/agent"}
    assert w.stalled(18.0) == {"/agent_2/agent", "/field"}
    w.observe(19.0, {"/field"})  # agent 2 was heard again: progress, and it is forgotten
    assert w.silent_since == {"/field": 8.0}
    assert w.stalled(28.9) == set()
    assert w.stalled(29.0) == {"/field"}


def test_a_restarted_node_gets_the_full_delay_again() -> None:
    w = _watch([(0.0, {"/agent_1/agent"})])
    assert w.stalled(10.0) == {"/agent_1/agent"}
    w.restarted(["/agent_1/agent"], 10.5)
    w.observe(12.0, {"/agent_1/agent"})  # the new process has not been heard yet
    assert w.stalled(20.4) == set()
    assert w.stalled(20.5) == {"/agent_1/agent"}


def test_names_the_hub_does_not_wait_for_are_ignored() -> None:
    w = _watch([(0.0, {"/hub", "/stray/node"})])
    assert w.silent_since == {}
    assert w.stalled(100.0) == set()


@given(st.lists(st.tuples(st.floats(0.0, 5.0), st.sets(st.sampled_from(sorted(NODES)))),
                max_size=20))
def test_only_silent_nodes_stall_and_never_before_the_delay(
        steps: list[tuple[float, set[str]]]) -> None:
    w = StallWatch(NODES)
    t = 0.0
    for dt, silent in steps:
        t += dt
        w.observe(t, silent)
        out = w.stalled(t)
        assert out <= silent
        assert all(t - w.silent_since[n] >= STALL_AFTER for n in out)
        assert len(out) <= most_restarted(len(NODES)) < len(NODES)


def test_a_process_is_idle_only_if_its_cpu_stood_still_over_the_whole_window() -> None:
    samples = [(0.0, 1.0), (5.0, 1.005), (10.0, 1.01), (12.0, 1.015)]
    assert not idle(samples, 9.9)  # the samples do not reach 10 s back yet
    assert idle(samples, 10.0)
    assert idle(samples, 12.0)  # from the sample at 0 s: 0.015 s in 12 s
    assert not idle([*samples, (13.0, 1.5)], 13.0)  # half a second: working
    assert not idle([], 100.0)


def test_the_cpu_of_this_process_grows_and_a_gone_one_has_none() -> None:
    first = process_cpu(os.getpid())
    assert first is not None
    sum(i * i for i in range(2_000_000))
    second = process_cpu(os.getpid())
    assert second is not None and second > first
    assert process_cpu(2**22 + 12345) is None  # beyond pid_max: no such process


HOSTS = {f"agent_{i}": (f"/agent_{i}/agent",) for i in range(30)}


def test_catch_up_restarts_replaces_each_unfed_process_once() -> None:
    assert catch_up_restarts(["/agent_3/agent"], HOSTS, []) == ["agent_3"]
    assert catch_up_restarts(["/agent_3/agent", "/agent_7/agent"], HOSTS,
                             ["agent_3"]) == ["agent_7"]
    assert catch_up_restarts(["/agent_3/agent"], HOSTS, ["agent_3"]) == []
    grouped = {"agents_0-3": tuple(f"/agent_{i}/agent" for i in range(4)),
               "agents_4-7": tuple(f"/agent_{i}/agent" for i in range(4, 8))}
    assert catch_up_restarts(["/agent_1/agent", "/agent_2/agent"], grouped, []) == [
        "agents_0-3"]  # one process, however many of its agents


def test_a_replacement_still_unfed_after_the_retry_time_is_replaced_again() -> None:
    t = 1000.0  # when agent_3 was last replaced (Unix s)
    done = {"agent_3": (1, t)}
    unfed = ["/agent_3/agent"]
    assert catch_up_again(unfed, HOSTS, done, t + CATCH_UP_RETRY - 0.1) == []  # too soon
    assert catch_up_again(unfed, HOSTS, done, t + CATCH_UP_RETRY) == ["agent_3"]
    assert catch_up_again([], HOSTS, done, t + 60) == []  # it caught up
    assert catch_up_again(["/agent_7/agent"], HOSTS, done, t + 60) == []  # never replaced
    assert catch_up_again(unfed, HOSTS, {"agent_3": (MAX_CATCH_UPS, t)}, t + 60) == []
    grouped = {"agents_0-3": tuple(f"/agent_{i}/agent" for i in range(4))}
    assert catch_up_again(["/agent_2/agent"], grouped, {"agents_0-3": (2, t)}, t + 15) == [
        "agents_0-3"]


def test_catch_up_restarts_nobody_when_many_are_unfed() -> None:
    """At most max(2, 30 // 10) = 3 of 30 processes are replaced, those done included."""
    three = [f"/agent_{i}/agent" for i in (1, 2, 3)]
    assert catch_up_restarts(three, HOSTS, []) == ["agent_1", "agent_2", "agent_3"]
    four = [f"/agent_{i}/agent" for i in (1, 2, 3, 4)]
    assert catch_up_restarts(four, HOSTS, []) == []  # the fault is in what feeds them
    assert catch_up_restarts(["/agent_4/agent"], HOSTS, ["agent_1", "agent_2", "agent_3"]) == []
    # Then the whole system is started anew (zo-launch --start-attempts).
    assert beyond_replacement(four, HOSTS, []) and not beyond_replacement(three, HOSTS, [])
    assert beyond_replacement(["/agent_4/agent"], HOSTS, ["agent_1", "agent_2", "agent_3"])
    assert not beyond_replacement([], HOSTS, [])


@given(st.sets(st.integers(0, 29)), st.sets(st.integers(0, 29)))
def test_catch_up_restarts_only_unfed_new_and_within_the_cap(unfed: set[int],
                                                             replaced: set[int]) -> None:
    names = [f"/agent_{i}/agent" for i in unfed]
    done = [f"agent_{i}" for i in replaced]
    out = catch_up_restarts(names, HOSTS, done)
    assert set(out) <= {f"agent_{i}" for i in unfed} - set(done)
    assert not out or len(set(out) | set(done)) <= most_restarted(len(HOSTS))
    if len({f"agent_{i}" for i in unfed} | set(done)) <= most_restarted(len(HOSTS)):
        assert set(out) == {f"agent_{i}" for i in unfed} - set(done)
        assert not beyond_replacement(names, HOSTS, done)
    else:
        assert out == [] and beyond_replacement(names, HOSTS, done)


def test_catch_up_is_on_by_default_only_for_runs_of_many_processes() -> None:
    from zo_field.launch.launcher import catch_up_enabled
    from zo_field.launch.stall import CATCH_UP_PROCESSES
    from zo_field.world import scenario
    small = scenario.load(scenario.builtin("default"))  # 7 agents: 9 processes
    assert 2 + small.n < CATCH_UP_PROCESSES
    assert not catch_up_enabled("auto", small, 1)
    assert catch_up_enabled("on", small, 1) and not catch_up_enabled("off", small, 1)
    import yaml
    doc = yaml.safe_load(scenario.builtin("lattice").read_text())
    doc["formation"]["rings"] = 4
    big = scenario.parse(doc)  # 61 agents
    assert catch_up_enabled("auto", big, 1)  # 63 processes
    assert not catch_up_enabled("auto", big, 16)  # 6 processes
    assert not catch_up_enabled("off", big, 1)


def test_settling_is_on_by_default_only_for_runs_of_many_processes() -> None:
    import yaml

    from zo_field.launch.launcher import settle_enabled
    from zo_field.launch.settle import SETTLE_PROCESSES
    from zo_field.world import scenario
    small = scenario.load(scenario.builtin("default"))  # 9 processes
    assert not settle_enabled("auto", small, 1)
    assert settle_enabled("on", small, 1) and not settle_enabled("off", small, 1)
    doc = yaml.safe_load(scenario.builtin("lattice").read_text())
    doc["formation"]["rings"] = 6
    doc["initial"] = {"kind": "random_box", "low": [-30.0, -30.0], "high": [30.0, 30.0],
                      "min_separation": 2.0}
    big = scenario.parse(doc)  # 127 agents
    assert 2 + big.n >= SETTLE_PROCESSES
    assert settle_enabled("auto", big, 1)  # 129 processes
    assert not settle_enabled("auto", big, 32)  # 6 processes
    assert not settle_enabled("off", big, 1)
