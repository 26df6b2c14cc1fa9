"""The launcher's choices that need no process: domain ids, run folders, arguments."""

from __future__ import annotations

import argparse
import functools
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from zo_field.launch import children, discovery, stall
from zo_field.launch.launcher import (
    DOMAIN_IDS,
    Child,
    DomainLock,
    Launch,
    Watch,
    build_children,
    ros_env,
    run_folder,
    transport_for,
    without_faults,
    write_ros_env,
)
from zo_field.launch.launcher import main as launch_main
from zo_field.world import scenario
from zo_msgs_py import environment
from zo_msgs_py.status import STATUS_FILE, StatusReader


def test_domain_locks_never_share_an_id_and_free_it_on_release(tmp_path: Path) -> None:
    locks = [DomainLock(tmp_path) for _ in range(len(DOMAIN_IDS))]
    ids = [lock.acquire() for lock in locks]
    assert sorted(ids) == list(DOMAIN_IDS)  # every id once, then none is left
    with pytest.raises(RuntimeError, match=r"every ROS_DOMAIN_ID in 1\.\.101 is in use"):
        DomainLock(tmp_path).acquire()
    with pytest.raises(RuntimeError, match=f"ROS_DOMAIN_ID {ids[3]} is in use"):
        DomainLock(tmp_path).acquire(ids[3])
    locks[3].release()
    assert DomainLock(tmp_path).acquire() == ids[3]
    assert (tmp_path / f"{ids[0]}.lock").read_text().strip().isdigit()  # the holder's PID
    for lock in locks:
        lock.release()


def test_run_folders_are_created_never_reused(tmp_path: Path) -> None:
    made = [run_folder(tmp_path / "runs", "default") for _ in range(3)]
    assert [p.name for p in made] == ["default", "default-2", "default-3"]
    assert all(p.is_dir() for p in made)


@pytest.mark.parametrize(("args", "message"), [
    (["--rate", "20"], "--rate and --duration apply to --mode realtime only"),
    (["--mode", "realtime", "--iterations", "5"], "--iterations applies to lockstep"),
    (["--mode", "realtime", "--duration", "0"], "--duration must be a number of seconds > 0"),
    (["--mode", "realtime", "--duration", "5", "--rate", "5000"],
     "--rate must be in (0, 1000] Hz, got 5000.0"),
])
def test_bad_realtime_arguments_exit_2_naming_them(tmp_path: Path, capsys, args, message
                                                   ) -> None:
    assert launch_main([*args, "--check", "--runs-dir", str(tmp_path / "runs")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_a_realtime_check_derives_the_run(tmp_path: Path, capsys) -> None:
    assert launch_main(["--mode", "realtime", "--duration", "12", "--check",
                        "--runs-dir", str(tmp_path / "runs")]) == 0
    assert "240 iterations" in capsys.readouterr().out  # 12 s of 20 Hz ticks


def test_discovery_server_environment(tmp_path: Path, monkeypatch) -> None:
    """A server variable of the caller's shell never reaches a node; in server mode the
    nodes are clients and ros_env.sh makes the ros2 CLI a super client."""
    monkeypatch.setenv(discovery.SERVER_VAR, "10.0.0.9:11811")
    monkeypatch.setenv(discovery.SUPER_CLIENT_VAR, "TRUE")
    monkeypatch.delenv(environment.FASTDDS_PROFILES_VAR, raising=False)
    plain = ros_env(7, "localhost", None)
    assert discovery.SERVER_VAR not in plain and discovery.SUPER_CLIENT_VAR not in plain
    text = write_ros_env(tmp_path, plain).read_text()
    assert f"unset {discovery.SERVER_VAR}" in text
    # The project's Fast DDS profile, for the nodes and for a tool that attaches.
    profile = str(environment.FASTDDS_PROFILES)
    assert plain[environment.FASTDDS_PROFILES_VAR] == profile
    assert f"export {environment.FASTDDS_PROFILES_VAR}={profile}" in text
    assert environment.FASTDDS_PROFILES_VAR not in ros_env(7, "subnet", None)
    served = discovery.client_env(ros_env(7, "server", None), "127.0.0.1:4242")
    assert served[environment.FASTDDS_PROFILES_VAR] == profile
    assert served["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert served[discovery.SERVER_VAR] == "127.0.0.1:4242"
    assert discovery.SUPER_CLIENT_VAR not in served
    text = write_ros_env(tmp_path, served).read_text()
    assert f"export {discovery.SERVER_VAR}=127.0.0.1:4242" in text
    assert f"export {discovery.SUPER_CLIENT_VAR}=TRUE" in text


def test_peers_do_not_apply_to_a_discovery_server(tmp_path: Path, capsys) -> None:
    code = launch_main(["--discovery", "server", "--peers", "10.0.0.2", "--runs-dir",
                        str(tmp_path), "--check"])
    assert code == 2
    assert "--peers applies to --discovery subnet or system_default" in capsys.readouterr().err


def test_the_discovery_server_starts_and_stops(tmp_path: Path) -> None:
    server = discovery.DiscoveryServer(tmp_path / "ds.log")
    try:
        assert server.proc.poll() is None
        assert server.address == f"127.0.0.1:{server.port}"
        assert discovery.READY_LINE in (tmp_path / "ds.log").read_text()
    finally:
        server.stop()
    assert server.proc.poll() is not None


def test_the_injected_faults_are_left_out_of_an_environment_and_nothing_else() -> None:
    env = {"ZO_FAULT_DEAF_AGENTS": "3", "ZO_FAULT_DEAF_CATCH_UP": "3", "ROS_DOMAIN_ID": "7",
           "PATH": "/bin"}
    assert without_faults(env) == {"ROS_DOMAIN_ID": "7", "PATH": "/bin"}
    assert "ZO_FAULT_DEAF_AGENTS" in env  # the caller's is left as it was


def test_a_node_process_and_its_threads_get_the_runs_scheduling_policy() -> None:
    """The policy is set between fork and exec, so the threads a node creates later (DDS's)
    inherit it; ``normal`` undoes a batch parent's."""
    code = ("import os, threading\n"
            "t = threading.Thread(target=lambda: print(os.sched_getscheduler(0)))\n"
            "t.start(); t.join(); print(os.sched_getscheduler(0))\n")
    run = functools.partial(subprocess.run, [sys.executable, "-c", code], capture_output=True,
                            text=True, check=True)
    assert run(preexec_fn=children.setup("batch")).stdout.split() == [str(os.SCHED_BATCH)] * 2
    children.set_policy("batch")  # this test's process, as a fork server under batch is
    try:
        out = run(preexec_fn=children.setup("normal")).stdout.split()
    finally:
        children.set_policy("normal")
    assert out == [str(os.SCHED_OTHER)] * 2
    assert os.sched_getscheduler(0) == os.SCHED_OTHER


def test_a_node_process_and_its_threads_get_the_nice_value_asked_for() -> None:
    code = ("import os, threading\n"
            "t = threading.Thread(target=lambda: print(os.getpriority(os.PRIO_PROCESS, 0)))\n"
            "t.start(); t.join(); print(os.getpriority(os.PRIO_PROCESS, 0))\n")
    run = functools.partial(subprocess.run, [sys.executable, "-c", code], capture_output=True,
                            text=True, check=True)
    assert run(preexec_fn=children.setup("normal", 10)).stdout.split() == ["10", "10"]
    assert run(preexec_fn=children.setup("normal")).stdout.split() == ["0", "0"]
    for bad in (-5, 20, 1.5):
        with pytest.raises(ValueError, match=f"got {bad}"):
            children.setup("normal", bad)  # type: ignore[arg-type]


def test_agents_run_at_nice_10_only_beyond_the_processes_per_core(tmp_path: Path,
                                                                   capsys) -> None:
    """127 agents as 129 processes on 2 cores: the hub and the field, each serving every
    agent, starved at an agent's share; 61 as 63, and the default run's 9, keep nice 0."""
    limit = children.DEMOTE_PER_CORE
    assert children.agent_nice(129, cores=2) == children.AGENT_NICE == 10
    assert children.agent_nice(63, cores=2) == children.agent_nice(9, cores=2) == 0
    assert children.agent_nice(2 * limit, cores=2) == 0
    assert children.agent_nice(2 * limit + 1, cores=2) == 10
    assert children.agent_nice(129, cores=4) == 0
    with pytest.raises(ValueError, match="got 0 and 2"):
        children.agent_nice(0, cores=2)
    doc = yaml.safe_load(scenario.builtin("lattice").read_text())
    doc["formation"]["rings"] = 6  # 127 agents
    doc["initial"] = {"kind": "random_box", "low": [-40.0, -40.0], "high": [40.0, 40.0],
                      "min_separation": 2.0}
    (tmp_path / "run").mkdir()
    launch = Launch(build_children(scenario.parse(doc), tmp_path / "run", tmp_path / "p", 1))
    assert len(launch.children) == 129
    launch.schedule("batch")  # as this machine's cores decide
    nice = children.agent_nice(129)
    assert {c.name: c.nice for c in launch.children} == {
        "field": 0, "hub": 0, **{f"agent_{i}": nice for i in range(127)}}
    assert {c.policy for c in launch.children} == {"batch"}
    launch.schedule("normal", 7)  # asked for: every agent, whatever the count
    assert {c.name: c.nice for c in launch.children} == {
        "field": 0, "hub": 0, **{f"agent_{i}": 7 for i in range(127)}}
    assert {c.policy for c in launch.children} == {"normal"}
    assert children.nice_problem(0) is None and children.nice_problem(19) is None
    assert children.nice_problem(-1) == "nice value must be an integer from 0 to 19, got -1"
    assert "got '3'" in str(children.nice_problem("3"))
    with pytest.raises(ValueError, match="got 20"):
        children.check_nice(20)
    assert launch_main(["--agent-nice", "20", "--check",
                        "--runs-dir", str(tmp_path / "runs")]) == 2
    assert "--agent-nice: nice value must be an integer from 0 to 19, got 20" in \
        capsys.readouterr().err
    (tmp_path / "grouped").mkdir()
    grouped = build_children(scenario.parse(doc), tmp_path / "grouped", tmp_path / "p", 32)
    assert [c.name for c in grouped if c.is_agent] == [
        "agents_0-31", "agents_32-63", "agents_64-95", "agents_96-126"]
    assert [c.name for c in grouped if not c.is_agent] == ["field", "hub"]


def test_a_node_process_leads_its_own_group_in_the_launchers_session() -> None:
    """Out of reach of the terminal's Ctrl-C (another process group), yet in the launcher's
    session and so its scheduling autogroup."""
    code = "import os; print(os.getpid(), os.getpgid(0), os.getsid(0))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, preexec_fn=children.setup("normal")).stdout.split()
    pid, pgid, sid = map(int, out)
    assert pgid == pid != os.getpgid(0)
    assert sid == os.getsid(0)


def test_dds_event_threads_are_kept_under_batch_only_beyond_the_processes_per_core() -> None:
    """127 agents as 129 processes on 2 cores keep them (a thread under SCHED_IDLE starved
    there holding its participant's lock); 61 as 63, and the 9 of the default run, do not."""
    keep = {environment.EVENT_THREADS_VAR: "keep"}
    limit = children.DEMOTE_PER_CORE
    assert children.event_threads_env(129, cores=2) == keep
    assert children.event_threads_env(63, cores=2) == children.event_threads_env(9, cores=2) == {}
    assert children.event_threads_env(2 * limit, cores=2) == {}
    assert children.event_threads_env(2 * limit + 1, cores=2) == keep
    assert children.event_threads_env(129, cores=4) == {}  # more cores, more room
    with pytest.raises(ValueError, match="got 0 and 2"):
        children.event_threads_env(0, cores=2)


def test_an_unknown_scheduling_policy_is_refused_naming_it(tmp_path: Path, capsys) -> None:
    with pytest.raises(ValueError, match="'fifo'"):
        children.setup("fifo")
    with pytest.raises(SystemExit) as exc:
        launch_main(["--scheduling", "fifo", "--check", "--runs-dir", str(tmp_path / "runs")])
    assert exc.value.code == 2 and "'fifo'" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_a_silent_field_is_restarted_at_most_twice_during_the_run_whatever_its_start_up(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """Its restarts in start-up (here the two it may have) do not count against the two it
    may have during the run; a third ``field_silent`` is said, not acted on."""
    field = Child("field", [sys.executable, "-c", "pass"], tmp_path / "field.log")
    field.proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    field.stall_restarts = stall.MAX_STALL_RESTARTS
    watch = Watch(argparse.Namespace(), Launch([field]), tmp_path, {},
                  StatusReader(tmp_path / STATUS_FILE))
    replaced: list[str] = []
    monkeypatch.setattr(watch, "replace", lambda c: replaced.append(c.name))
    try:
        for k in range(3):
            watch.restart_silent_field({"k": k, "seconds": 10.0})
    finally:
        field.proc.kill()
        field.proc.wait()
    assert replaced == ["field", "field"]
    out = capsys.readouterr().out
    assert "restarting it (1/2)" in out and "restarting it (2/2)" in out
    assert "not restarting it: it was restarted 2 times already" in out


def test_auto_transport_is_udp_from_sixteen_node_processes_with_a_server() -> None:
    sc = scenario.load(scenario.builtin("default"))  # 7 agents
    doc = yaml.safe_load(scenario.builtin("lattice").read_text())
    doc["formation"]["rings"] = 2
    big = scenario.parse(doc)  # 19 agents
    assert transport_for("auto", sc, 1) == "shm"  # 9 processes
    assert big.n == 19
    assert transport_for("auto", big, 1) == "udp"  # 21 processes
    assert transport_for("auto", big, 2) == "shm"  # 12 processes
    assert transport_for("auto", big, 1, "localhost") == "shm"  # simple discovery
    assert transport_for("shm", big, 1) == "shm" and transport_for("udp", sc, 7) == "udp"
    udp = ros_env(7, "server", None, transport="udp")
    assert udp[environment.FASTDDS_PROFILES_VAR] == str(environment.FASTDDS_UDP_PROFILES)
    assert environment.FASTDDS_PROFILES_VAR not in ros_env(7, "subnet", None, transport="udp")
