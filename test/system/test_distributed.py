"""The distributed system: real processes, real Fast DDS, an isolated domain.

1. The default scenario as 9 processes: every topic and iteration in the bag, and the
   trajectory equal to the reference simulator's.
2. Graph introspection: each agent subscribes to exactly its own and its neighbours'
   pose and measurement topics, its range sensor and /clock.
3. Parameters listed and read through a parameter client; bad values refused with a reason.
4. SIGINT to the launcher mid-run: a complete, valid bag and no process left.
5. SIGKILL to the hub mid-run: the bag is recoverable to within a second of the kill.
"""

from __future__ import annotations

import json
import os
import signal
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from mcap.reader import make_reader
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from zo_field import sim
from zo_field.bag import tools as bagtools
from zo_field.bag.reader import read_run
from zo_field.bag.recorder import recover
from zo_field.launch import shm
from zo_field.world import scenario
from zo_msgs_py import topics

from .conftest import alive, thread_policies, wait_for

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
DEFAULT = scenario.load(scenario.builtin("default"))
LONG = "1000000"


def _bag_counts(bag: Path) -> dict[str, int]:
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        return {c.topic: c.msgcount for c in reader.connections}


def test_default_scenario_as_nine_processes_matches_the_simulator(launched) -> None:
    k_total = 220
    run = launched("--iterations", str(k_total), name="default")
    assert run.wait(timeout=180) == 0, run.output
    pids = run.pids()
    assert len(pids) == 9 and len(set(pids.values())) == 9  # field, hub, 7 agents
    assert not any(alive(p) for p in pids.values())
    bag = run.folder / "bag"
    counts = _bag_counts(bag)
    expected = topics.all_topics(DEFAULT.n)
    assert set(counts) == set(expected)
    for i in range(DEFAULT.n):
        assert counts[topics.pose(i)] == k_total + 1
        assert counts[topics.measurement(i)] == k_total + 1
        assert counts[topics.proximity(i)] == k_total
        assert counts[topics.command(i)] == k_total
        assert counts[topics.telemetry(i)] == k_total
    assert counts[topics.CLOCK] == k_total + 1
    assert counts[topics.FIELD_MINIMISER] == k_total + 1
    rec = read_run(bag, DEFAULT.n, DEFAULT.dimension, DEFAULT.dt)
    assert rec.iterations == k_total
    assert not np.isnan(rec.x).any() and not np.isnan(rec.u).any()
    ref = sim.simulate(DEFAULT, iterations=k_total)
    np.testing.assert_allclose(rec.x, ref.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rec.telemetry["lambda"], ref.lam, rtol=0, atol=1e-9)
    summary = json.loads((run.folder / "summary.json").read_text())
    assert summary["iterations"] == k_total and summary["bound_violations"] == 0
    for name in ("trajectories.png", "error.png"):
        assert (run.folder / name).stat().st_size > 10_000
    assert len(list((run.folder / "logs").glob("*.log"))) == 9
    run.status.poll()
    done = run.status.last("done")
    assert done is not None and done["k"] == k_total
    # Iteration 0 to the last step, then the wait for the last messages and the bag's close.
    assert 0 < done["stepped_seconds"] <= done["seconds"], done


@pytest.fixture
def probe(launched):
    """A long run, and an rclpy node of the test's own in the same domain."""
    run = launched("--iterations", LONG, name="long")
    wait_for(lambda: run.iteration() >= 20, 90, "the run to reach iteration 20")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=run.domain)
    node = Node("probe", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    yield run, node, ex
    ex.remove_node(node)
    node.destroy_node()
    ex.shutdown()
    rclpy.try_shutdown(context=ctx)


def _spin_until(ex: SingleThreadedExecutor, predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.05)
        if predicate():
            return
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _call(ex: SingleThreadedExecutor, future, timeout: float = 10.0):
    ex.spin_until_future_complete(future, timeout_sec=timeout)
    assert future.done(), "parameter service did not answer"
    return future.result()


def test_graph_parameters_and_sigint(probe) -> None:
    run, node, ex = probe
    # -- 2. graph introspection --------------------------------------------------------
    ros_own = {"/parameter_events"}
    for i in range(DEFAULT.n):
        nbs = DEFAULT.formation.neighbours[i]
        want = {topics.pose(i), topics.measurement(i), topics.proximity(i)}
        want |= {topics.pose(j) for j in nbs} | {topics.measurement(j) for j in nbs}
        got: set[str] = set()

        def subscribed(i: int = i, want: set[str] = want) -> bool:
            nonlocal got
            try:
                got = {t for t, _ in node.get_subscriber_names_and_types_by_node(
                    topics.AGENT_NODE, topics.namespace(i))}
            except Exception:
                return False
            return want <= got

        _spin_until(ex, subscribed, 20, f"agent {i}'s subscriptions in the graph")
        assert want <= got and got - want <= ros_own, (i, sorted(got - want))
        non_neighbours = set(range(DEFAULT.n)) - set(nbs) - {i}
        assert not any(topics.pose(j) in got for j in non_neighbours)
        assert topics.CLOCK not in got  # time is the stamps: no /clock callback per iteration

    # -- 3. parameters ------------------------------------------------------------------
    client = AsyncParameterClient(node, topics.agent_node_fqn(3))
    assert client.wait_for_services(timeout_sec=15)
    names = _call(ex, client.list_parameters()).result.names
    for name in ("agent_id", "neighbours", "desired_displacements", "lambda0", "c", "use_sim_time"):
        assert name in names
    values = _call(ex, client.get_parameters(["neighbours", "lambda0", "use_sim_time"])).values
    assert list(values[0].integer_array_value) == list(DEFAULT.formation.neighbours[3])
    assert values[1].double_value == DEFAULT.agent.lambda0
    assert values[2].bool_value is False
    refused = _call(ex, client.set_parameters([Parameter("lambda0", value=2.0)])).results[0]
    assert not refused.successful and "lambda0" in refused.reason and "2.0" in refused.reason
    refused = _call(ex, client.set_parameters([Parameter("agent_id", value=5)])).results[0]
    assert not refused.successful and "read-only" in refused.reason
    ok = _call(ex, client.set_parameters([Parameter("c", value=50.0)])).results[0]
    assert ok.successful
    hub = AsyncParameterClient(node, "/" + topics.HUB_NODE)
    assert hub.wait_for_services(timeout_sec=15)
    refused = _call(ex, hub.set_parameters([Parameter("command_timeout", value=-1.0)])).results[0]
    assert not refused.successful
    assert "command_timeout" in refused.reason and "-1.0" in refused.reason

    # -- 4. SIGINT to the launcher mid-run ----------------------------------------------
    pids = run.pids()
    run.proc.send_signal(signal.SIGINT)
    assert run.wait(timeout=60) == 130, run.output
    assert not any(alive(p) for p in pids.values()), "a node process was left running"
    bag = run.folder / "bag"
    with (bag / "bag.mcap").open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None, "bag has no summary: not closed"
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["message_count"] == summary.statistics.message_count
    rec = read_run(bag, DEFAULT.n, DEFAULT.dimension, DEFAULT.dt)
    assert rec.iterations >= 20
    # Every iteration that has any command has all of them, and its poses.
    assert not np.isnan(rec.u[:-1]).any() and not np.isnan(rec.x[:-1]).any()


def test_sigkill_to_the_hub_leaves_a_recoverable_bag(launched, tmp_path: Path) -> None:
    run = launched("--iterations", LONG, name="killed")
    wait_for(lambda: run.iteration() >= 50, 90, "the run to reach iteration 50")
    time.sleep(0.5)  # let the hub write for a while after its last progress line
    pids = run.pids()
    killed_at = time.time_ns()
    os.kill(pids["hub"], signal.SIGKILL)
    assert run.wait(timeout=60) == 1
    assert "node hub exited with status -9" in run.output
    assert f"--- last lines of {run.folder / 'logs' / 'hub.log'} ---" in run.output
    assert "nodes ready; iteration 0" in run.output  # the tail is the hub's own log
    assert not any(alive(p) for p in pids.values())
    got = recover(run.folder / "bag", tmp_path / "recovered")
    assert got.truncated and got.messages > 50 * 40
    with AnyReader([tmp_path / "recovered"], default_typestore=TYPESTORE) as reader:
        last = max(t for _, t, _ in reader.messages())
    # At most the open chunk: it is finished every 0.25 s while the hub records.
    assert killed_at - last <= 500_000_000, f"lost {(killed_at - last) / 1e9:.2f} s"


def test_several_agents_per_process_give_the_same_run(launched) -> None:
    run = launched("--iterations", "60", "--agents-per-process", "4", "--no-report",
                   name="grouped")
    assert run.wait(timeout=120) == 0, run.output
    assert sorted(run.pids()) == ["agents_0-3", "agents_4-6", "field", "hub"]
    rec = read_run(run.folder / "bag", DEFAULT.n, DEFAULT.dimension, DEFAULT.dt)
    np.testing.assert_allclose(rec.x, sim.simulate(DEFAULT, iterations=60).x, rtol=0, atol=1e-9)


@pytest.mark.parametrize("transport", ["shm", "udp"])
def test_topic_data_over_either_transport_gives_the_same_run(launched, transport: str) -> None:
    """--transport udp: no node (forked) holds a shared-memory port, and the run is the
    simulator's, as with shared memory."""
    k_total = 400
    run = launched("--iterations", str(k_total), "--transport", transport, "--fork-server",
                   "--no-report", name=f"over_{transport}")
    wait_for(lambda: run.iteration() >= 1, 90, "the run to begin")
    ports = {name: shm.participant_ports(pid) for name, pid in run.pids().items()}
    assert run.wait(timeout=180) == 0, run.output
    assert f"topic data over {transport}," in run.output
    for name, (shm_ports, udp_ports) in ports.items():
        assert udp_ports, name  # discovery is UDP either way
        assert bool(shm_ports) == (transport == "shm"), (name, shm_ports)
    rec = read_run(run.folder / "bag", DEFAULT.n, DEFAULT.dimension, DEFAULT.dt)
    np.testing.assert_allclose(rec.x, sim.simulate(DEFAULT, iterations=k_total).x,
                               rtol=0, atol=1e-9)


def test_bad_scenario_is_refused_before_any_process_starts(launched, tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    doc = yaml.safe_load(scenario.builtin("default").read_text())
    doc["algorithm"]["c"] = -100.0
    bad.write_text(yaml.safe_dump(doc))
    run = launched(str(bad), name="bad")
    assert run.wait(timeout=60) == 2
    assert "scenario key 'algorithm.c' must be > 0, got -100.0" in run.output
    assert not run.folder.exists()


def test_set_overrides_reach_every_node_and_the_bag(launched) -> None:
    run = launched("--iterations", "30", "--no-report", "--set", "formation.shape=hexagon",
                   "--set", "algorithm.c=50", name="override")
    assert run.wait(timeout=120) == 0, run.output
    assert len(run.pids()) == 8  # field, hub, 6 agents
    doc = yaml.safe_load((run.folder / "scenario.yaml").read_text())
    assert doc["formation"]["shape"] == "hexagon" and doc["algorithm"]["c"] == 50
    sc = scenario.parse(doc)
    _, rec = bagtools.load_run(run.folder / "bag")  # the bag carries the overridden scenario
    np.testing.assert_allclose(rec.x, sim.simulate(sc, iterations=30).x, rtol=0, atol=1e-9)


def _check_logs(folder: Path) -> None:
    """Every node logged its start, its readiness and its end, and nothing went wrong."""
    logs = {p.stem: p.read_text(errors="replace") for p in (folder / "logs").glob("*.log")}
    assert len(logs) == 9, sorted(logs)
    for name, text in logs.items():
        assert "FATAL" not in text and "Traceback" not in text, (name, text[-2000:])
        assert "started (pid" in text and "stopping:" in text, (name, text[-2000:])
        assert ("ready" in text) if name != "hub" else ("nodes ready; iteration 0" in text)
    assert list((folder / "logs" / "ros").glob("*")), "rcl's log files are in the run folder"


def test_a_run_and_a_ctrl_c_leave_clean_logs(launched) -> None:
    done = launched("--iterations", "40", "--no-report", name="clean")
    assert done.wait(timeout=120) == 0, done.output
    _check_logs(done.folder)
    stopped = launched("--iterations", "1000000", name="ctrlc")
    wait_for(lambda: stopped.iteration() >= 30, 90, "iteration 30")
    stopped.proc.send_signal(signal.SIGINT)
    assert stopped.wait(timeout=60) == 130, stopped.output
    _check_logs(stopped.folder)


def test_a_node_that_never_gets_ready_ends_the_start_up_naming_it(launched) -> None:
    # The deadline leaves room for the checks below on a slow host: on 2026-12-21, with the
    # host slowed about 2.5x, agent 0's participant came so late that 8 s ran out during
    # the 3 s of checks, and the stopping nodes' threads were read. It must also end the
    # start before the launcher can mend it: agent 4, silent for 10 s, is restarted
    # (zo_field.launch.stall), and with a deadline of 20 s its replacement was once ready
    # in time and the run began (restarted after 12 s).
    run = launched("--startup-timeout", "13", "--start-attempts", "1", name="stuck")
    wait_for(lambda: "agent_4" in run.pids(), 60, "the agents to start")
    os.kill(run.pids()["agent_4"], signal.SIGSTOP)  # alive, but never answers discovery
    pids = run.pids()
    # While the start-up waits, no node demotes its DDS event thread: discovery needs it.
    waiting = {(False, os.SCHED_BATCH), (True, os.SCHED_BATCH)}
    wait_for(lambda: thread_policies(pids["agent_0"]) == waiting, 30, "agent 0's participant")
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        assert thread_policies(pids["agent_0"]) == waiting
        time.sleep(0.2)
    assert run.wait(timeout=90) == 1, run.output
    assert "did not all start within 13 s (--startup-timeout, start 1/1); stopping the run" \
        in run.output
    assert "/agent_4/agent" in run.output.split("Not ready:")[1]
    assert not any(alive(p) for p in pids.values())


def test_a_start_that_misses_its_deadline_is_made_anew_and_the_run_is_whole(launched) -> None:
    # Agent 4 never answers discovery in the first start, which the restart of single
    # processes does not mend within the deadline (it waits 10 s): the launcher ends every
    # node and starts the system anew (forked from the same fork server). A third start is
    # allowed: the second has the same 8 s, in which no single restart can mend a node
    # stuck in Fast DDS either (seen once in CI, 2026-12-23: the new agent 4 never said
    # it started); the launcher then says what that node was doing, and so does this test.
    run = launched("--startup-timeout", "8", "--start-attempts", "3", "--fork-server",
                   "--iterations", "40", "--no-report", name="anew")
    wait_for(lambda: "agent_4" in run.pids(), 60, "the agents to start")
    first = run.pids()
    os.kill(first["agent_4"], signal.SIGSTOP)
    assert run.wait(timeout=240) == 0, run.output
    assert "start 1/3); starting the system anew" in run.output
    assert "starting every node anew (start 2/3, --start-attempts)" in run.output
    # What the stopped process was doing, from outside (zo_field.launch.stacks).
    assert f"agent_4: pid {first['agent_4']}: " in run.output, run.output
    assert "T do_signal_stop" in run.output, run.output
    if "start 2/3); starting the system anew" in run.output:
        warnings.warn(f"the second start failed too:\n{run.output}", stacklevel=1)
    assert not any(alive(p) for p in first.values())
    again = run.pids()
    assert set(again) == set(first) and not set(again.values()) & set(first.values())
    events = [json.loads(line)["event"]
              for line in (run.folder / "status.jsonl").read_text().splitlines()]
    retry = events.index("retry")
    assert "started" not in events[:retry] and events[retry + 1:].count("started") == 1
    assert (run.folder / "logs" / "bag_of_start_1").is_dir()  # the failed start's, kept
    sc, rec = bagtools.load_run(run.folder / "bag")
    assert rec.iterations == 40
    np.testing.assert_array_equal(rec.x, sim.simulate(sc, iterations=40).x)


def test_noisy_lossy_faulty_sensors_give_the_simulator_s_run(launched) -> None:
    """The field node reads through the same seeded sensor model as the simulator: lost and
    faulty readings travel as "no reading", agents act without them, and every recorded
    value equals the simulator's."""
    sensors = ("sensors={noise: 0.5, dropout: 0.05, faults: [{agent: 3, kind: nan, from: 20, "
               "to: 40}, {agent: 5, kind: stuck, from: 50, to: 70}]}")
    run = launched("--iterations", "90", "--no-report", "--set", sensors, name="sensors")
    assert run.wait(timeout=180) == 0, run.output
    sc, rec = bagtools.load_run(run.folder / "bag")
    assert sc.sensors.dropout == 0.05
    ref = sim.simulate(sc, iterations=90)
    lost = np.isnan(ref.y)
    assert lost[20:40, 3].all() and lost.sum() > 25
    np.testing.assert_array_equal(rec.y[:90], ref.y)  # NaN where the field sent no reading
    assert rec.y_heard is not None and rec.y_heard[:90].all()  # ... but every one was sent
    np.testing.assert_allclose(rec.x, ref.x, rtol=0, atol=1e-9)
    checked, bad = bagtools.verify(run.folder / "bag")
    assert bad == [] and checked == 90 * sc.n
