"""Real-time mode with real processes: agents on their own timers, the hub on the wall clock.

The scenario is the default one started beside the path (so that a run of tens of seconds
reaches the steady state); lockstep is the reference simulator on the same scenario and the
same number of seconds.
"""

from __future__ import annotations

import json
import os
import re
import signal
import time

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from zo_field.bag.reader import load_run
from zo_field.bag.tools import info, verify, verify_main
from zo_field.sim import metrics, simulate
from zo_field.world import scenario

from .conftest import alive, wait_for

NEAR = "initial={kind: random_box, low: [0.0, -16.0], high: [12.0, -6.0], min_separation: 1.5}"
SECONDS = 40.0
#: A real-time run's steady error may exceed lockstep's by at most this factor.
FACTOR = 1.5


def _lockstep_error() -> float:
    doc = scenario.apply_overrides(yaml.safe_load(scenario.builtin("default").read_text()),
                                   [NEAR])
    sc = scenario.parse(doc)
    sc = sc.replace(iterations=round(SECONDS / sc.dt))
    return float(metrics(simulate(sc), sc)["mean_error"])


def test_a_realtime_run_forms_tracks_and_its_bag_verifies(launched, capsys) -> None:
    run = launched("--mode", "realtime", "--duration", str(SECONDS), "--set", NEAR,
                   name="rt")
    assert run.wait(timeout=SECONDS + 120) == 0, run.output
    summary = json.loads((run.folder / "summary.json").read_text())
    lockstep = _lockstep_error()
    assert summary["in_shape_at"] is not None and summary["tracking_at"] is not None, summary
    assert summary["in_shape_at"] <= summary["tracking_at"] + 20
    assert summary["mean_error"] <= FACTOR * lockstep, (summary["mean_error"], lockstep)
    assert summary["min_pairwise_distance"] > 1.0  # r_safe
    timing = summary["realtime"]
    assert timing["tick_seconds"] == pytest.approx(0.05)
    for a in timing["agents"]:  # 10 Hz timers, each stepping on a newer tick
        assert 6.0 <= a["update_rate_hz"] <= 10.5, a
        assert a["neighbours_left_out"] < 0.05, a
    bag = run.folder / "bag"
    with (bag / "bag.mcap").open("rb") as f:
        assert make_reader(f).get_summary() is not None
    facts = info(bag)
    assert facts["mode"] == "realtime"
    checked, bad = verify(bag)
    assert checked >= 0.6 * 7 * 10 * SECONDS and not bad, bad[:3]
    assert verify_main([str(bag)]) == 0
    out = capsys.readouterr().out
    assert f"all {checked} commands match" in out and "real-time bag:" in out
    assert "## Real time" in (run.folder / "report.md").read_text()


def absences(events: list[str], agent: int) -> list[tuple[int, int | None]]:
    """The (tick found absent, tick back) of each of the agent's absences, in order, as
    the hub says them on /diagnostics; None for one not ended."""
    spans: list[tuple[int, int | None]] = []
    for m in events:
        if re.search(rf"no command from agents \[.*\b{agent}\b.*\]", m):
            if not spans or spans[-1][1] is not None:
                spans.append((int(re.search(r"tick (\d+)", m).group(1)), None))
        elif spans and spans[-1][1] is None and f"agent {agent} is back" in m:
            spans[-1] = (spans[-1][0], int(re.search(r"at tick (\d+)", m).group(1)))
    return spans


def test_absences_pairs_each_absence_with_the_back_that_ends_it() -> None:
    events = ["tick 9: no command from agents [3] within 0.5 s; held",
              "agent 3 is back at tick 12",
              "tick 72: no command from agents [3] within 0.5 s; held",
              "agent 3 is back at tick 104",
              "tick 110: no command from agents [13, 3] within 0.5 s; held",
              "tick 111: no command from agents [1] within 0.5 s; held",
              "agent 3 is back at tick 140",
              "tick 200: no command from agents [3] within 0.5 s; held"]
    assert absences(events, 3) == [(9, 12), (72, 104), (110, 140), (200, None)]
    assert absences(events, 1) == [(111, None)]
    assert absences(events, 2) == []


def test_a_hub_stopped_for_a_while_says_it_ran_late_and_blames_no_agent_for_it(launched) -> None:
    """The hub's process stopped for 1.5 s (SIGSTOP, a loaded host at its worst): on waking
    its integration crosses about 30 ticks at once. No agent could hear a tick meanwhile,
    so the hub says it ran late and counts none of them absent in those ticks (the CI
    failure of 2026-12-22: the hub called all seven absent after such a stall, and named the
    tick the integration began from, though the agents had moved after it). Any absence
    reported stands still from the tick after the one it names. (Later absences can
    follow: a command sent during the stop may wait in the hub's queue for more than the
    timeout after it wakes; seen in 3 of 7 runs, about 40 ticks after the stop.)"""
    run = launched("--mode", "realtime", "--duration", "12", "--set", NEAR, "--no-report",
                   name="rtstop")
    wait_for(lambda: run.iteration() >= 40, 60, "tick 40")
    hub = run.pids()["hub"]
    os.kill(hub, signal.SIGSTOP)
    try:
        time.sleep(1.5)
    finally:
        os.kill(hub, signal.SIGCONT)
    assert run.wait(timeout=120) == 0, run.output
    sc, rec = load_run(run.folder / "bag")
    events = [m for _, m in rec.events]
    late = [re.match(r"tick (\d+): the hub ran ([\d.]+) s late \(its process did not run\)", m)
            for m in events]
    said = [(int(m.group(1)), float(m.group(2))) for m in late if m]
    assert len(said) == 1 and said[0][0] >= 40 and said[0][1] >= 1.2, events
    k_late, crossed = said[0][0], int(said[0][1] / sc.dt)  # the ticks the stall crossed
    for i in range(sc.n):
        spans = absences(events, i)
        assert not [a for a, _ in spans if k_late <= a <= k_late + crossed], (i, events)
        for k_from, k_to in spans:  # others, on a loaded host
            held = rec.x[k_from + 1:k_to, i]
            np.testing.assert_array_equal(held, np.broadcast_to(held[:1], held.shape),
                                          err_msg=f"agent {i}, ticks {k_from + 1}..{k_to}: "
                                                  f"{events}")
    # Everyone commanded again after the stall, to the end.
    last = max(k for k, _ in rec.velocity)
    for i in range(sc.n):
        assert max(k for k, a in rec.velocity if a == i) >= last - 4, i


@pytest.mark.parametrize("death", ["continue", "respawn"])
def test_a_killed_agent_is_held_and_the_run_goes_on(launched, death: str) -> None:
    """As in lockstep: the hub holds the dead agent in place and says so; with --respawn
    the restarted agent is heard again ("back") and commands to the end."""
    victim = 3
    run = launched("--mode", "realtime", "--duration", "25", "--set", NEAR,
                   "--on-agent-death", death, "--no-report", name=f"rt{death}")
    wait_for(lambda: run.iteration() >= 0, 60, "the run to start")
    pids = run.pids()
    # Real time keeps wake-up preemption (lockstep's nodes run under SCHED_BATCH).
    assert {n: os.sched_getscheduler(p) for n, p in pids.items()} == dict.fromkeys(
        pids, os.SCHED_OTHER)
    wait_for(lambda: run.iteration() >= 60, 60, "tick 60")
    k_kill = run.iteration()
    os.kill(pids[f"agent_{victim}"], signal.SIGKILL)
    assert run.wait(timeout=120) == 0, run.output
    assert "(scheduling normal)" in run.output
    assert ("going on without it" in run.output) == (death == "continue")
    assert ("restarting it" in run.output) == (death == "respawn")
    assert not any(alive(p) for p in run.pids().values())
    sc, rec = load_run(run.folder / "bag")
    events = [m for _, m in rec.events]
    last = max(k for k, _ in rec.velocity)
    for i in range(sc.n):  # the others went on commanding to the end
        if i != victim:
            assert max(k for k, a in rec.velocity if a == i) >= last - 4, i
    # Every absence, the kill's and any other (a slow start, or a respawned agent silent
    # again for the timeout on a loaded host), is held in place until the "back" that
    # ends it, or to the end.
    spans = absences(events, victim)
    for k_from, k_to in spans:
        held = rec.x[k_from + 1:k_to, victim]  # (empty if back on a command sent before)
        np.testing.assert_array_equal(held, np.broadcast_to(held[:1], held.shape),
                                      err_msg=f"ticks {k_from + 1}..{k_to}: {events}")
    after = [(a, b) for a, b in spans if a >= k_kill]
    assert after, events
    if death == "continue":
        assert after == [(after[0][0], None)], events
    else:
        assert after[0][1] is not None and after[0][1] > after[0][0], events
        assert after[-1][1] is not None, events  # and back at the end
        assert max(k for k, a in rec.velocity if a == victim) >= last - 4
