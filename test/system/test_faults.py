"""Faults with real processes: agents killed, the field killed, bad input."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from zo_field import sim
from zo_field.bag.reader import read_run
from zo_field.bag.tools import info, verify
from zo_field.launch import children, shm
from zo_field.launch.launcher import main as launch_main
from zo_field.world import scenario
from zo_msgs_py import runtime
from zo_msgs_py.status import START_GRACE, STATUS_FILE, StatusReader, read_status

from .conftest import LOCKSTEP_POLICIES, LaunchedRun, alive, thread_policies, wait_for

DEFAULT = scenario.load(scenario.builtin("default"))


def _ports(pid: int) -> tuple[set[int], set[int]]:
    """Process ``pid``'s shared-memory ports and UDP ports."""
    return set(shm.lock_ports(pid)), set(shm.bound_ports(pid))


@pytest.mark.parametrize("run_index", range(10))
def test_an_agent_killed_at_a_random_iteration(launched, run_index: int) -> None:
    """Even runs restart the agent (--respawn), odd runs leave it dead.

    A restarted agent needs a few seconds (Python start-up, discovery) to rejoin, and a fixed
    iteration count can end the run first on a busy machine. So a respawn run is open-ended:
    the test waits for the hub to hear the agent again, lets 20 more iterations pass, and ends
    the run with SIGINT. A run that goes on without the agent ends by itself, after 3000
    iterations: the test sees the hub's iteration in its progress, once a second, so the kill
    lands about a second of iterations in (near 270 on 2026-12-18), and a run of 300 could
    end before it.
    """
    rng = np.random.default_rng(run_index)
    victim = int(rng.integers(DEFAULT.n))
    at = int(rng.integers(15, 70))
    respawn = run_index % 2 == 0
    k_total = 1_000_000 if respawn else 3000
    args = ["--iterations", str(k_total), "--command-timeout", "0.5", "--no-report"]
    run = launched(*args, "--on-agent-death", "respawn" if respawn else "continue",
                   name=f"kill{run_index}")
    wait_for(lambda: run.iteration() >= 0, 60, "the run to start")
    before = run.pids()
    wait_for(lambda: _hub_k(run.folder) >= at, 60, f"iteration {at}")
    dead_ports = _ports(before[f"agent_{victim}"])
    assert all(dead_ports), dead_ports  # its participant's shared-memory and UDP ports
    dead_segments = shm.own_segments(before[f"agent_{victim}"])
    assert dead_segments  # its participant's sample memory (two with the project's profile)
    os.kill(before[f"agent_{victim}"], signal.SIGKILL)
    if respawn:
        back = re.compile(rf"agent {victim} is back at iteration (\d+)")
        try:
            wait_for(lambda: back.search(_hub_log(run.folder)) is not None, 90,
                     f"agent {victim} to rejoin")
        except AssertionError as exc:  # keep what the logs say: the tmp folder goes
            log = run.folder / "logs" / f"agent_{victim}.log"
            raise AssertionError(f"{exc}\n--- agent log ---\n{log.read_text()[-3000:]}"
                                 f"\n--- hub log ---\n{_hub_log(run.folder)[-3000:]}") from exc
        k_back = int(back.findall(_hub_log(run.folder))[-1])
        # The new process got port numbers of its own: with the dead one's, it once matched
        # every peer and heard nothing (zo_field.launch.shm.reserved, shm.held).
        # The launcher writes the new PID after it has seen the new participant start, which can
        # come after the hub has heard it (seen once: 37 ms after its "started").
        wait_for(lambda: run.pids()[f"agent_{victim}"] != before[f"agent_{victim}"], 10,
                 f"the new agent {victim}'s PID")
        new_ports = _ports(run.pids()[f"agent_{victim}"])
        shared = [a & b for a, b in zip(new_ports, dead_ports, strict=True)]
        assert new_ports[0] and not any(shared), (
            f"new (shared memory, UDP): {new_ports}, dead: {dead_ports}")
        wait_for(lambda: _hub_k(run.folder) >= k_back + 20, 60, f"iteration {k_back + 20}")
        run.proc.send_signal(signal.SIGINT)
        assert run.wait(timeout=60) == 130, run.output
    else:
        assert run.wait(timeout=180) == 0, run.output
    after = run.pids()
    stuck = _stuck_field_restarted(run.output, before["field"])
    for name, pid in before.items():  # no other node crashed or was restarted, but a
        if name not in {f"agent_{victim}", *stuck}:  # field the launcher found stuck
            assert after[name] == pid, (name, run.output)
    assert bool(re.search(rf"node agent_{victim} exited with status -?\d+; restarting it",
                          run.output)) == respawn
    assert ("going on without it" in run.output) == (not respawn)
    assert not any(alive(p) for p in after.values())
    # The killed participant's segment, which Fast DDS never removes, is gone with the run.
    assert not any((shm.SHM_DIR / n).exists() for n in dead_segments), run.output
    assert re.search(r"removed zombie Fast DDS shared memory [^\n]* \d+ segment\(s\)",
                     run.output), run.output
    bag = run.folder / "bag"
    with (bag / "bag.mcap").open("rb") as f:
        assert make_reader(f).get_summary() is not None  # valid, closed bag
    facts = info(bag)
    # Under load another agent may miss the 0.5 s too and be reported (and rejoin) with it.
    assert victim in _reported_absent(facts["faults"]), facts
    rec = read_run(bag, DEFAULT.n, DEFAULT.dimension, DEFAULT.dt)
    # SIGINT may cut the last iteration short; every one before it is whole.
    whole = slice(None, -1) if respawn else slice(None)
    assert not np.isnan(rec.x[whole]).any()  # every iteration recorded, for every agent
    others = [i for i in range(DEFAULT.n) if i != victim]
    # No other agent missed a command, except while the hub held it: under load an agent
    # can miss the 0.5 s too, then act on the next iteration first and never send the one
    # it missed (the respawned process's start-up is such a load).
    missed = np.isnan(rec.u[whole][:, others, 0])
    held = _held(facts["faults"], DEFAULT.n, missed.shape[0])[:, others]
    assert not (missed & ~held).any(), np.argwhere(missed & ~held)[:5]
    silent = np.isnan(rec.u[whole][:, victim, 0])
    if respawn:
        assert any(f"agent {victim} is back" in e for e in facts["faults"]), facts
        assert not silent[k_back + 1:].any(), "the restarted agent missed commands after rejoining"
    else:
        assert facts["agents"][str(victim)]["cmd_vel"] < k_total
        for j, i in enumerate(others):  # every command, but those missed while held
            n_cmd = facts["agents"][str(i)]["cmd_vel"]
            assert k_total - int(held[:, j].sum()) <= n_cmd <= k_total, (i, n_cmd)
    # The dead agent is held in place: its pose does not change while it is silent.
    k_silent = np.flatnonzero(silent)
    assert k_silent.size > 0
    np.testing.assert_array_equal(rec.x[k_silent + 1, victim], rec.x[k_silent, victim])


def _stuck_field_restarted(output: str, pid: int) -> set[str]:
    """{"field"} if the launcher said it restarted the field process ``pid`` as stuck, else
    {}. A participant can get stuck in Fast DDS 2.14's shared-memory port recovery
    (eProsima/Fast-DDS#6485, zo_field.launch.stall) when a peer dies or is replaced, and the
    launcher then replaces the field as designed: seen in CI after a killed agent (10 kills
    per CI run) and after a deaf agent's replacement. Such a restart is a second, announced
    fault that the fault tests tolerate; their own claims stay checked."""
    said = re.search(rf"the field \(pid {pid}\) has answered no pose for [\d.]+ s in "
                     r"iteration \d+, though its process lives; restarting it \(1/2\)", output)
    return {"field"} if said else set()


def _reported_absent(faults: list[str]) -> set[int]:
    """Agents named in the hub's "no command from agents [...]" events."""
    out: set[int] = set()
    for text in faults:
        m = re.search(r"no command from agents \[([\d, ]+)\]", text)
        if m:
            out.update(int(a) for a in m.group(1).split(","))
    return out


def _held(faults: list[str], n: int, k_total: int) -> np.ndarray:
    """(iteration, agent) pairs the hub held: from its "iteration k: no command from agents
    [...]" event up to the agent's "agent i is back at iteration k" (or the end)."""
    held = np.zeros((k_total, n), bool)
    events = []
    for text in faults:
        m = re.search(r"iteration (\d+): no command from agents \[([\d, ]+)\]", text)
        if m:
            events += [(int(m.group(1)), int(a), True) for a in m.group(2).split(",")]
        m = re.search(r"agent (\d+) is back at iteration (\d+)", text)
        if m:
            events.append((int(m.group(2)), int(m.group(1)), False))
    since: dict[int, int] = {}
    for k, i, absent in sorted(events):
        if absent:
            since.setdefault(i, k)
        elif i in since:
            held[since.pop(i):k + 1, i] = True
    for i, k in since.items():
        held[k:, i] = True
    return held


def _hub_log(folder: Path) -> str:
    log = folder / "logs" / "hub.log"
    return log.read_text(errors="replace") if log.exists() else ""


def _hub_k(folder: Path) -> int:
    reader = StatusReader(folder / STATUS_FILE)
    reader.poll()
    return reader.iteration()


def test_the_field_killed_ends_the_run_naming_it_with_a_valid_bag(launched) -> None:
    run = launched("--iterations", "1000000", name="field")
    wait_for(lambda: run.iteration() >= 20, 60, "iteration 20")
    pids = run.pids()
    os.kill(pids["field"], signal.SIGKILL)
    assert run.wait(timeout=60) == 1
    assert "node field exited with status -9" in run.output
    assert f"--- last lines of {run.folder / 'logs' / 'field.log'} ---" in run.output
    assert not any(alive(p) for p in pids.values())
    with (run.folder / "bag" / "bag.mcap").open("rb") as f:
        assert make_reader(f).get_summary() is not None




def _ended_whole_after_the_fields_silence(run: LaunchedRun, k_total: int
                                          ) -> tuple[dict, dict]:
    """(the hub's "done", the bag's facts) of a run that did all its iterations and whose
    bag records the field's silence and its return, once each."""
    run.status.poll()
    done = run.status.last("done")
    assert done is not None and done["k"] == k_total, done
    facts = info(run.folder / "bag")
    events = [f for f in facts["faults"] if "the field" in f]
    assert len(events) == 2 and "has not answered its poses" in events[0], facts["faults"]
    assert "the field answers again" in events[1], facts["faults"]
    return done, facts


def test_a_silent_field_over_udp_is_waited_for_not_restarted(launched) -> None:
    """Over UDP (``--transport udp``) a field silent for 10 s is late, not stuck: the
    launcher says so and keeps it (a new one would have to discover every node anew);
    when it answers again the agents step again, and the run ends whole."""
    k_total = 1500
    run = launched("--iterations", str(k_total), "--no-report", "--transport", "udp",
                   name="late_field")
    wait_for(lambda: run.iteration() >= 20, 60, "iteration 20")
    before = run.pids()
    os.kill(before["field"], signal.SIGSTOP)

    def said_silent() -> bool:
        run.status.poll()
        return run.status.last("field_silent") is not None

    wait_for(said_silent, 60, "the hub's field_silent")
    os.kill(before["field"], signal.SIGCONT)
    assert run.wait(timeout=240) == 0, run.output
    pid = before["field"]
    assert re.search(rf"the field \(pid {pid}\) has answered no pose for [\d.]+ s in "
                     r"iteration \d+, though its process lives; not restarting it: its topic "
                     r"data go over UDP", run.output), run.output
    assert "restarting it (" not in run.output
    assert run.pids() == before  # nobody restarted, the field least of all
    _ended_whole_after_the_fields_silence(run, k_total)


def test_a_field_stuck_during_the_run_is_restarted_and_the_agents_step_again(
        launched) -> None:
    """A field whose participant gets stuck in the middle of the run (zo_field.launch.stall),
    here stopped (SIGSTOP) once the run is under way: no agent gets its reading, so every
    one is held in every iteration. After 10 s without ground truth the hub says the field
    is silent, and the launcher kills it and starts it anew; the new field answers the next
    poses, and the agents step again to the end of the run."""
    k_total = 2000
    run = launched("--iterations", str(k_total), "--no-report", name="stuck_field")
    wait_for(lambda: run.iteration() >= 20, 60, "iteration 20")
    before = run.pids()
    os.kill(before["field"], signal.SIGSTOP)
    assert run.wait(timeout=240) == 0, run.output
    said = re.findall(r"the field \(pid (\d+)\) has answered no pose for ([\d.]+) s in "
                      r"iteration (\d+), though its process lives; restarting it \((\d)/2\)",
                      run.output)
    assert [(pid, restart) for pid, _, _, restart in said] == [(str(before["field"]), "1")], (
        run.output)
    assert float(said[0][1]) >= 10  # FIELD_SILENT_AFTER
    after = run.pids()
    assert after["field"] != before["field"] and not alive(before["field"])
    assert {k: v for k, v in after.items() if k != "field"} == {
        k: v for k, v in before.items() if k != "field"}  # nobody else restarted
    done, facts = _ended_whole_after_the_fields_silence(run, k_total)
    # An agent-iteration is either commanded or held (and a command may come late for
    # an iteration it was held in: at most one such iteration, at the field's return).
    commands = sum(facts["agents"][str(i)]["cmd_vel"] for i in range(DEFAULT.n))
    unheld = DEFAULT.n * k_total - done["held"]
    assert done["held"] >= DEFAULT.n and unheld <= commands < unheld + DEFAULT.n, (
        facts["agents"], done)
    # The iterations the field missed stand still, one after the other, from the one the
    # field was stopped in (in the iterations at either end some agents may have had their
    # readings); the group moved in every other.
    rec = read_run(run.folder / "bag", DEFAULT.n, DEFAULT.dimension, DEFAULT.dt)
    still = [k for k in range(k_total) if np.array_equal(rec.x[k + 1], rec.x[k])]
    assert still and still == list(range(still[0], still[0] + len(still))), still
    assert 20 <= still[0] <= int(said[0][2]) <= still[-1] + 1, (still, said)
    assert DEFAULT.n * len(still) <= done["held"] <= DEFAULT.n * (len(still) + 2), (still, done)


@pytest.mark.parametrize("victim", ["agent_3", "hub"])
def test_a_node_stalled_in_start_up_is_restarted_and_the_run_is_whole(launched,
                                                                       victim: str) -> None:
    """A node process that never reaches the graph, as one whose Fast DDS participant has
    deadlocked (zo_field.launch.stall): here stopped (SIGSTOP) as soon as it exists, before
    it can be heard. The launcher kills it and starts it anew, and the run is whole."""
    run = launched("--iterations", "60", name="stall")
    wait_for(lambda: victim in run.pids(), 30, "the nodes to start")
    before = run.pids()
    os.kill(before[victim], signal.SIGSTOP)
    assert run.wait(timeout=180) == 0, run.output
    after = run.pids()
    assert after[victim] != before[victim]
    assert {k: v for k, v in after.items() if k != victim} == {
        k: v for k, v in before.items() if k != victim}  # nobody else restarted
    assert not alive(before[victim])
    if victim == "hub":
        said = re.findall(r"the hub \(pid (\d+)\) has said nothing for (\d+) s and used no "
                          r"CPU; restarting it \((\d)/2\)", run.output)
        assert said == [(str(before["hub"]), said[0][1], "1")], run.output
        quiet = int(said[0][1])
    else:
        said = re.findall(r"the hub has not heard (\S+) \((\S+), pid (\d+)\) for (\d+) s"
                          r"[^\n]*restarting it \((\d)/2\)", run.output)
        assert said == [("/agent_3/agent", victim, str(before[victim]), said[0][3], "1")], (
            run.output)
        quiet = int(said[0][3])
    assert quiet >= 10, run.output  # stall.STALL_AFTER
    assert run.output.count("restarting it") == 1, run.output
    facts = info(run.folder / "bag")
    assert facts["iterations"] == 60 and facts["faults"] == [], facts
    assert all(facts["agents"][str(i)]["cmd_vel"] == 60 for i in range(DEFAULT.n)), facts


@pytest.mark.parametrize("fork", [False, True], ids=["cold", "forked"])
def test_an_agent_deaf_from_the_start_is_replaced_and_catches_up_on_iteration_0(
        launched, fork: bool) -> None:
    """An agent process whose participant hears nothing (zo_field.launch.stall), here
    injected: agent 3's first process drops every input. It stays alive and says its
    start-up status, so the hub names it unfed in iteration 0 and waits; the launcher
    replaces it by one with --catch-up, which gets iteration 0's inputs, sent before it
    existed, from the hub's and the field's transient-local history. Nobody is held, nobody
    else is restarted, and the run equals the simulator."""
    k_total = 40
    run = launched(*(["--fork-server"] if fork else []), "--iterations", str(k_total),
                   "--no-report", "--catch-up", "on", name="deaf",
                   env={runtime.FAULT_DEAF: "3"})
    # The processes once the run has begun: before that, on a slow host, the launcher may
    # restart a node it finds stalled in start-up (seen once, the field, in a CI run).
    wait_for(lambda: run.iteration() >= 0, 60, "the run to start")
    before = run.pids()
    assert run.wait(timeout=180) == 0, run.output
    said = re.findall(r"(\S+) \((\S+), pid (\d+)\) sent no command of iteration 0 within 3 s"
                      r"[^\n]*replacing it by one that catches up", run.output)
    assert said == [("/agent_3/agent", "agent_3", str(before["agent_3"]))], run.output
    after = run.pids()
    assert after["agent_3"] != before["agent_3"] and not alive(before["agent_3"])
    # Nobody else is replaced, but for a field the launcher finds stuck (seen once in CI
    # right after the deaf agent's replacement); the run must be whole all the same.
    stuck = _stuck_field_restarted(run.output, before["field"])
    assert {k: v for k, v in after.items() if k not in {"agent_3", *stuck}} == {
        k: v for k, v in before.items() if k not in {"agent_3", *stuck}}, run.output
    log = (run.folder / "logs" / "agent_3.log").read_text()
    assert log.count(runtime.FAULT_DEAF) == 1, log  # the first process only
    # The deaf one stopped cleanly (its participant said it was leaving), then the new one.
    # A replacement that never caught up is replaced once more (seen in CI, 2026-12-23: it
    # never said it was ready), which is announced; stuck, it may need SIGKILL.
    retries = run.output.count("still sent no command of iteration 0; replacing it once more")
    assert 2 <= log.count("stopping: on SIGINT") <= 2 + retries, log
    run.status.poll()
    done = run.status.last("done")
    assert done is not None and done["held"] == 0, (done, run.output)
    facts = info(run.folder / "bag")
    unfed = [f for f in facts["faults"] if "most likely their participant hears nothing" in f]
    assert len(unfed) == 1 and "agents [3]" in unfed[0], facts["faults"]
    assert facts["faults"] == unfed  # no second publisher flagged, nobody held
    assert all(facts["agents"][str(i)]["cmd_vel"] == k_total for i in range(DEFAULT.n)), facts
    rec = read_run(run.folder / "bag", DEFAULT.n, DEFAULT.dimension, DEFAULT.dt)
    np.testing.assert_array_equal(rec.x, sim.simulate(DEFAULT, iterations=k_total).x)
    offered = _offered_durability(run.folder / "bag")
    assert {offered[t] for t in ("/agent_3/pose", "/agent_3/proximity",
                                 "/agent_3/measurement")} == {"transient_local"}
    assert offered["/agent_3/cmd_vel"] == "volatile"


def test_a_replacement_that_stays_unfed_is_replaced_once_more(launched) -> None:
    """Agent 3's first process and its first replacement both hear nothing (injected). The
    hub says every 3 s that agent 3 still lacks its command of iteration 0; 15 s after the
    first replacement the launcher says what that one is doing and replaces it once more,
    without the injected fault. Iteration 0 then completes within the hub's 60 s, nobody
    is held, and the run equals the simulator."""
    k_total = 30
    run = launched("--fork-server", "--iterations", str(k_total), "--no-report",
                   "--catch-up", "on", name="deaf_twice",
                   env={runtime.FAULT_DEAF: "3", runtime.FAULT_DEAF_CATCH_UP: "3"})
    wait_for(lambda: run.iteration() >= 0, 60, "the run to start")
    first = run.pids()["agent_3"]
    wait_for(lambda: run.pids().get("agent_3") != first, 30, "the first replacement")
    second = run.pids()["agent_3"]
    assert run.wait(timeout=180) == 0, run.output
    assert re.findall(r"\(agent_3, pid (\d+)\) sent no command of iteration 0 within 3 s",
                      run.output) == [str(first)], run.output
    again = re.findall(r"/agent_3/agent \(agent_3\), replaced (\d+) s ago, still sent no "
                       r"command of iteration 0; replacing it once more \(2/3\)\. It was "
                       r"pid (\d+): \d+ threads: [^;]+; Python, innermost first: (\S+)",
                       run.output)
    assert len(again) == 1 and again[0][1] == str(second), run.output
    assert 15 <= int(again[0][0]) < 30, again  # stall.CATCH_UP_RETRY, then the next status
    third = run.pids()["agent_3"]
    assert third not in (first, second) and not alive(first) and not alive(second)
    log = (run.folder / "logs" / "agent_3.log").read_text()
    assert log.count(runtime.FAULT_DEAF_CATCH_UP) == 1, log  # the first replacement only
    assert log.count(f"{runtime.FAULT_DEAF}:") == 1, log
    assert log.count("(most recent call first)") >= 1, log  # its stacks, for the record
    run.status.poll()
    done = run.status.last("done")
    assert done is not None and done["held"] == 0, (done, run.output)
    facts = info(run.folder / "bag")
    assert all(facts["agents"][str(i)]["cmd_vel"] == k_total for i in range(DEFAULT.n)), facts
    rec = read_run(run.folder / "bag", DEFAULT.n, DEFAULT.dimension, DEFAULT.dt)
    np.testing.assert_array_equal(rec.x, sim.simulate(DEFAULT, iterations=k_total).x)


@pytest.mark.parametrize("fork", [False, True], ids=["cold", "forked"])
def test_a_start_where_too_many_agents_hear_nothing_is_made_anew(launched, fork: bool) -> None:
    """Every agent of the first start hears nothing (injected; seen once in the wild after
    a restarted field came up with shared-memory errors): too many to replace one by one,
    so the launcher ends every node and starts the system anew, where the injected fault
    no longer holds (a forked node has it unset by the fork server). Nobody is held and the
    run equals the simulator."""
    k_total = 30
    run = launched(*(["--fork-server"] if fork else []), "--iterations", str(k_total),
                   "--no-report", "--catch-up", "on", name="alldeaf",
                   env={runtime.FAULT_DEAF: ",".join(map(str, range(DEFAULT.n)))})
    wait_for(lambda: "agent_6" in run.pids(), 60, "the nodes to start")
    first = run.pids()
    assert run.wait(timeout=240) == 0, run.output
    assert (f"{DEFAULT.n} agents sent no command of iteration 0 within 3 s yet still say their "
            "start-up status, too many to replace one by one") in run.output, run.output
    assert "starting every node anew (start 2/2, --start-attempts)" in run.output
    assert "catches up" not in run.output  # nobody was replaced one by one
    again = run.pids()
    assert not set(again.values()) & set(first.values())
    assert not any(alive(p) for p in first.values())
    for i in range(DEFAULT.n):  # the fault held in the first start only
        log = (run.folder / "logs" / f"agent_{i}.log").read_text()
        assert log.count(runtime.FAULT_DEAF) == 1, log
    events = [e["event"] for e in read_status(run.folder / "status.jsonl")]
    retry = events.index("retry")
    assert "unfed" in events[:retry] and "unfed" not in events[retry:]
    assert (run.folder / "logs" / "bag_of_start_1").is_dir()
    run.status.poll()
    done = run.status.last("done")
    assert done is not None and done["held"] == 0, done
    rec = read_run(run.folder / "bag", DEFAULT.n, DEFAULT.dimension, DEFAULT.dt)
    np.testing.assert_array_equal(rec.x, sim.simulate(DEFAULT, iterations=k_total).x)


def _offered_durability(bag: Path) -> dict[str, str]:
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    out = {}
    for t in meta["topics_with_message_count"]:
        profiles = t["topic_metadata"]["offered_qos_profiles"]
        if isinstance(profiles, str):
            profiles = yaml.safe_load(profiles)
        out[t["topic_metadata"]["name"]] = profiles[0]["durability"]
    return out


def test_a_small_run_offers_volatile_inputs_and_waits_for_nobody_unfed(launched) -> None:
    """--catch-up auto in the default run of 9 processes: off. The inputs are offered
    volatile (transient local costs the lockstep about a tenth of its rate), and an alive
    agent that hears nothing is held after the command timeout, as in any iteration."""
    run = launched("--iterations", "20", "--no-report", "--command-timeout", "1.0",
                   name="small", env={runtime.FAULT_DEAF: "4"})
    assert run.wait(timeout=120) == 0, run.output
    assert "catches up" not in run.output
    run.status.poll()
    done = run.status.last("done")
    assert done is not None and done["held"] == 20, done
    assert run.status.last("unfed") is None
    offered = _offered_durability(run.folder / "bag")
    assert {offered[t] for t in ("/agent_4/pose", "/agent_4/proximity",
                                 "/agent_4/measurement")} == {"volatile"}


def test_an_agent_that_ends_in_iteration_0_is_held_after_the_command_timeout(
        launched) -> None:
    """The wait for an unfed agent is only for one still alive: an agent that ends before
    it has answered iteration 0 stops saying its status and is held after the command
    timeout, as in any other iteration, not after the 60 s grace. It ends on SIGINT: a
    SIGKILLed participant can leave another process stuck in Fast DDS's port recovery
    (eProsima/Fast-DDS#6485), seen once here as a second agent held all run."""
    run = launched("--iterations", "30", "--no-report", "--command-timeout", "1.0",
                   "--on-agent-death", "continue", "--catch-up", "on", name="dead0",
                   env={runtime.FAULT_DEAF: "2"})
    wait_for(lambda: run.iteration() >= 0, 60, "iteration 0")
    os.kill(run.pids()["agent_2"], signal.SIGINT)
    assert run.wait(timeout=120) == 0, run.output
    assert "catches up" not in run.output, run.output
    run.status.poll()
    done = run.status.last("done")
    assert done is not None and done["seconds"] < START_GRACE, done
    facts = info(run.folder / "bag")
    assert facts["agents"]["2"]["cmd_vel"] == 0, facts
    assert any(f.startswith("/hub: iteration 0: no command from agents [2") for f in
               facts["faults"]), facts["faults"]


_PROBE = """
import os, sys
import rclpy
from zo_msgs_py import runtime
rclpy.init()
node = rclpy.create_node("probe")
demoted = runtime.demote_event_threads()
for task in os.listdir("/proc/self/task"):
    comm = open(f"/proc/self/task/{task}/comm").read().strip()
    print(comm, os.sched_getscheduler(int(task)), int(task) in demoted)
node.destroy_node()
rclpy.try_shutdown()
"""


@pytest.mark.parametrize(("policy", "kept"), [("batch", False), ("normal", False),
                                             ("batch", True)])
def test_only_a_batch_process_puts_its_dds_event_thread_under_sched_idle(
        domain: int, policy: str, kept: bool) -> None:
    """A node process under batch (the lockstep's) demotes Fast DDS's event thread and no
    other; under normal (real time's) every thread keeps its policy, and so under batch
    with ZO_EVENT_THREADS=keep (``kept``: what the launcher sets for a run of many
    processes per core, zo_field.launch.children.event_threads_env)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env.pop(runtime.EVENT_THREADS_VAR, None)
    if kept:
        env.update(children.event_threads_env(children.DEMOTE_PER_CORE + 1, cores=1))
    out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                         text=True, timeout=60, check=True,
                         preexec_fn=children.setup(policy)).stdout
    threads = [(comm, int(p), d == "True") for comm, p, d in
               (line.rsplit(" ", 2) for line in out.splitlines())]
    events = [t for t in threads if t[0].startswith(runtime.EVENT_THREAD_PREFIX)]
    others = [t for t in threads if t not in events]
    assert events and others, threads  # a participant's threads, and the process's own
    if policy == "batch" and not kept:
        assert all(p == os.SCHED_IDLE and d for _, p, d in events), events
        assert all(p == os.SCHED_BATCH and not d for _, p, d in others), others
    else:
        own = children.POLICIES[policy]
        assert all(p == own and not d for _, p, d in threads), threads


def assert_in_launchers_session(pid: int, launcher: int, name: str) -> None:
    """A node leads its own process group (the terminal's Ctrl-C reaches the launcher
    alone) in the launcher's session, so in its autogroup: one task group for the whole
    run, not one per node (zo_field.launch.children)."""
    assert os.getpgid(pid) == pid, name
    assert os.getsid(pid) == os.getsid(launcher) != pid, name
    group = Path(f"/proc/{pid}/autogroup")
    if group.exists():  # Linux with CONFIG_SCHED_AUTOGROUP
        assert group.read_text() == Path(f"/proc/{launcher}/autogroup").read_text(), name


def test_children_run_isolated_on_localhost_with_the_runs_domain(launched) -> None:
    run = launched("--iterations", "1000000", name="env")
    wait_for(lambda: run.iteration() >= 0, 60, "the run to start")
    for name, pid in run.pids().items():
        env = dict(kv.split("=", 1) for kv in
                   Path(f"/proc/{pid}/environ").read_text().split("\0") if "=" in kv)
        assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST", name
        assert env["ROS_DOMAIN_ID"] == str(run.domain), name
        assert "ROS_STATIC_PEERS" not in env
        # Every thread, DDS's too; the event thread once the node has begun (within its
        # heartbeat's period).
        wait_for(lambda pid=pid: thread_policies(pid) == LOCKSTEP_POLICIES, 10,
                 f"{name}'s threads to take the lockstep's policies")
        assert_in_launchers_session(pid, run.proc.pid, name)
    # ros_env.sh gives a shell the very same settings, to attach the ros2 CLI in one step.
    attach = run.folder / "ros_env.sh"
    shell = subprocess.run(["bash", "-c", f"ROS_STATIC_PEERS=x; source {attach} && env"],
                           capture_output=True, text=True, check=True).stdout
    sourced = dict(line.split("=", 1) for line in shell.splitlines() if "=" in line)
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION"):
        assert sourced[key] == env[key], key
    assert "ROS_STATIC_PEERS" not in sourced


def test_zombie_shm_ports_of_the_runs_domain_are_removed_before_its_nodes_start(
        tmp_path: Path, domain: int) -> None:
    """What a killed process leaves in /dev/shm (a port file, no lock file) on the port a
    node of this run will listen on, and a segment; the launcher removes them and the run is
    whole."""
    port = shm.domain_ports(domain)[11]  # the user-data port of the domain's first node
    planted = [shm.SHM_DIR / f"fastrtps_port{port}", shm.SHM_DIR / f"sem.fastrtps_port{port}_mutex"]
    # And a killed participant's segment with its lock file, held by nobody.
    segment = f"fastrtps_{domain:016x}"
    planted += [shm.SHM_DIR / segment, shm.SHM_DIR / f"{segment}_el"]
    old = time.time() - 3600.0
    for f in planted:
        f.write_bytes(b"\xff" * 64)
        os.utime(f, (old, old))
    run = LaunchedRun(tmp_path / "runs", "zombie", domain, ["--iterations", "20"])
    try:
        assert run.wait(120) == 0, run.output
        assert not any(f.exists() for f in planted), run.output
    finally:
        run.kill()
        for f in planted:
            f.unlink(missing_ok=True)
    # One line says both: "... killed: 1 port(s) 52411 and 1 segment(s) (0.0 MiB)".
    assert re.search(rf"removed zombie Fast DDS shared memory [^\n]*: \d+ port\(s\) [^\n]*"
                     rf"{port}[^\n]* and \d+ segment\(s\) \(\d+\.\d MiB\)",
                     run.output), run.output
    facts = info(run.folder / "bag")
    assert facts["iterations"] == 20 and facts["faults"] == []


_scalars = st.one_of(st.none(), st.booleans(), st.integers(-3, 3), st.floats(allow_nan=True),
                     st.text(max_size=4), st.lists(st.integers(-2, 2), max_size=3))
_keys = st.sampled_from(["dimension", "agents", "iterations", "seed", "formation.shape",
                         "formation.side", "field.Q", "field.kind", "field.path.radius",
                         "algorithm.c", "algorithm.r_safe", "algorithm.lambda0",
                         "algorithm.sensing_radius", "initial.low", "initial.kind", "bogus"])


@settings(max_examples=40, deadline=None)
@given(key=_keys, value=_scalars)
def test_bad_scenarios_are_refused_before_any_process(tmp_path_factory, key, value) -> None:
    doc = yaml.safe_load(scenario.builtin("default").read_text())
    *parents, last = key.split(".")
    node = doc
    for p in parents:
        node = node[p]
    node[last] = value
    try:
        scenario.parse(doc)
        return  # a valid variation: nothing to refuse
    except scenario.ScenarioError:
        pass
    tmp = tmp_path_factory.mktemp("bad")
    path = tmp / "s.yaml"
    path.write_text(yaml.safe_dump(doc))
    assert launch_main([str(path), "--runs-dir", str(tmp / "runs")]) == 2
    assert not (tmp / "runs").exists()


@pytest.mark.parametrize(("edit", "message"), [
    (lambda d: d.update(agents=6), "'agents' = 6 but formation"),
    (lambda d: d.update(formation={"shape": "custom", "positions": [[0, 0], [4, 0], [8, 0]],
                                   "edges": [[0, 1], [1, 2]]}), "agent 0 has 1 neighbours"),
    (lambda d: d["field"].update(Q=[[1.0, 2.0], [2.0, 1.0]]), "positive definite"),
    (lambda d: d["algorithm"].update(c=-1.0), "'algorithm.c' must be > 0, got -1.0"),
    (lambda d: d.update(iterations="ten"), "'iterations' must be an integer, got 'ten'"),
])
def test_hand_written_bad_scenarios_exit_2_naming_the_key(tmp_path: Path, capsys, edit,
                                                          message: str) -> None:
    doc = yaml.safe_load(scenario.builtin("default").read_text())
    edit(doc)
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(doc))
    assert launch_main([str(path), "--runs-dir", str(tmp_path / "runs")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_a_fork_server_run_keeps_each_node_its_own_isolated_process(launched) -> None:
    """--fork-server: every node forked from one pre-imported interpreter, still a process
    of its own with the run's environment and its own log; the run equals a cold one."""
    run = launched("--fork-server", "--iterations", "60", "--no-report", name="fork")
    assert run.wait(timeout=120) == 0, run.output
    # 9 processes on any host: their event threads go idle once the run has begun.
    assert (f"{DEFAULT.n + 2} processes (scheduling batch, DDS event threads idle once "
            "started)") in run.output
    pids = run.pids()
    assert len(set(pids.values())) == len(pids) == DEFAULT.n + 2
    assert not any(alive(p) for p in pids.values())
    for name in pids:
        log = (run.folder / "logs" / f"{name}.log").read_text()
        assert "started (pid" in log, name
    rec = read_run(run.folder / "bag", DEFAULT.n, DEFAULT.dimension, DEFAULT.dt)
    assert not np.isnan(rec.x).any()
    checked, bad = verify(run.folder / "bag")
    assert checked == 60 * DEFAULT.n and not bad


def test_fork_server_children_carry_the_runs_environment_and_respawn(launched) -> None:
    run = launched("--fork-server", "--respawn", "--iterations", "1000000",
                   "--command-timeout", "0.5", name="forkenv")
    wait_for(lambda: run.iteration() >= 0, 60, "the run to start")
    before = run.pids()
    for name, pid in before.items():
        env = dict(kv.split("=", 1) for kv in
                   Path(f"/proc/{pid}/environ").read_text().split("\0") if "=" in kv)
        assert env["ROS_DOMAIN_ID"] == str(run.domain), name
        assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST", name
        wait_for(lambda pid=pid: thread_policies(pid) == LOCKSTEP_POLICIES, 10,  # the server's
                 f"{name}'s threads to take the lockstep's policies")
        assert_in_launchers_session(pid, run.proc.pid, name)
    os.kill(before["agent_2"], signal.SIGKILL)  # forked again by the server, and rejoins
    wait_for(lambda: "agent 2 is back" in _hub_log(run.folder), 90, "agent 2 to rejoin")
    assert run.pids()["agent_2"] != before["agent_2"]
    wait_for(lambda: thread_policies(run.pids()["agent_2"]) == LOCKSTEP_POLICIES, 10,
             "the new agent 2's threads to take the lockstep's policies")
    run.proc.send_signal(signal.SIGINT)
    assert run.wait(timeout=60) == 130, run.output
    assert not any(alive(p) for p in run.pids().values())
