"""The launcher: one scenario, the field, the hub and n agents, each its own OS process.

``zo-launch [SCENARIO]`` (also ``scripts/zo_launch.py``):

* validates the scenario first (exit status 2 and a message naming key and value);
* creates ``runs/<name>/`` (``runs/<name>-2``, … if it exists: nothing is overwritten,
  and launchers started together never share one)
  with ``scenario.yaml``, ``params.yaml`` (standard ROS 2 parameters file for every node),
  ``logs/<node>.log``, the bag ``bag/``, ``summary.json`` and the figures;
* isolates DDS by default: its own ``ROS_DOMAIN_ID`` (one of 1–101 that no other run on
  the machine holds, :class:`DomainLock`) and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``;
  ``--discovery subnet`` with ``--peers`` for a multi-machine run (``ROS_STATIC_PEERS``);
  ``--discovery server`` starts a Fast DDS discovery server on 127.0.0.1 for the run and
  makes every node its client (:mod:`zo_field.launch.discovery`): start-up no longer grows
  with the square of the processes (61 agents as 63 processes);
* refuses before anything starts a run the machine has no memory or disk for, and says
  so if the disk fills up during the run (the hub exits with ``EXIT_BAG_WRITE``);
* shows progress on a terminal (iteration, iterations per second, tracking error);
* stops every child cleanly: SIGINT, then SIGTERM, then SIGKILL after a grace period, on
  Ctrl-C, SIGTERM, the end of the run, or when a node dies (then it exits 1 and prints the
  node's name and the tail of its log). Children get SIGKILL if the launcher itself dies
  (``PR_SET_PDEATHSIG``), so no orphan is left.
* ``--agents-per-process K`` hosts K agent nodes per process (one executor), same topics.
* ``--fork-server`` forks every node from one interpreter that has imported the nodes
  (:mod:`zo_field.launch.forkserver`) instead of starting a cold one per node.
* ``--transport auto|shm|udp``: topic data between the node processes over Fast DDS's
  shared memory (``zo_msgs_py/fastdds_profiles.xml``) or UDP on 127.0.0.1
  (``fastdds_udp.xml``); ``auto`` (the default) takes UDP from :data:`UDP_PROCESSES` node
  processes with ``--discovery server``, where the shared-memory transport breaks under
  load (:mod:`.stall`).
* ``--scheduling batch|normal``: every node process runs under Linux ``SCHED_BATCH`` (the
  lockstep's default) or ``SCHED_OTHER`` (real time's) (:mod:`zo_field.launch.children`);
  under batch each node's Fast DDS event thread goes under ``SCHED_IDLE`` once the run has
  begun, except in runs of more than :data:`children.DEMOTE_PER_CORE` node processes per
  core (``ZO_EVENT_THREADS=keep`` in their environment, unless the caller's shell sets it).
* ``--agent-nice N``: every agent process runs at nice value N (0-19), the field and the
  hub at 0; by default :data:`children.AGENT_NICE` beyond
  :data:`children.DEMOTE_PER_CORE` node processes per core, where the hub and the field,
  each serving every agent, got too small a share of the cores, else 0
  (:mod:`zo_field.launch.children`).
* ``--mode realtime`` (lockstep is the default): no node waits for another. The hub
  integrates ẋ = v on the wall clock, each agent steps on its own timer (``--rate HZ``,
  per-agent rates and jitter in the scenario's ``realtime:`` section,
  :mod:`zo_field.world.timing`) with the newest inputs it holds, and ``--duration S`` ends
  the run. The run folder's ``scenario.yaml`` is the derived scenario (ticks of the sensor
  rate, drift per tick), which the bag carries too.
* ``--on-agent-death stop|continue|respawn``: when an agent process dies the run stops
  (default), goes on without it (the hub holds it in place, its neighbours use what they
  still hear), or restarts it (``--respawn`` for short; at most ``--max-respawns`` times
  each) so that it rejoins at the current iteration from the hub's pose. When the field or
  the hub dies the run always stops.
* Before iteration 0, a node process whose nodes the hub has not heard for 10 s while the
  start-up stood still is killed and started anew, at most twice (a Fast DDS 2.14
  participant can deadlock in start-up and never reach the graph: :mod:`.stall`).
* When a start fails in a way the restarts of single processes cannot mend (the nodes
  miss ``--startup-timeout``, for instance with a third of the agents unheard after the hub
  was restarted; or in iteration 0 more agents are unfed than may be replaced one by one,
  :func:`stall.beyond_replacement`), every node is ended, their shared-memory ports
  removed, and the whole system started anew, up to ``--start-attempts`` starts in all
  (default 2; each gets the whole timeout). The failed start's bag goes to
  ``logs/bag_of_start_N``; the status channel says ``retry``.
* ``--catch-up auto|on|off``: in iteration 0, an agent that sends no command but still
  says its start-up status (its participant hears nothing, :mod:`.stall`) is stopped and
  replaced by one started with ``--catch-up``, which gets the iteration's inputs from the
  hub's and the field's transient-local history (:func:`catch_up_enabled`; ``auto``: from
  :data:`stall.CATCH_UP_PROCESSES` node processes).
* ``--settle auto|on|off``: once every node is ready, iteration 0 waits until the node
  processes and the discovery server are quiet, DDS discovery settled (:mod:`.settle`;
  ``auto``: from :data:`settle.SETTLE_PROCESSES` node processes): the hub's start gate,
  the file ``start_gate`` of the run folder, which the launcher makes then.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import yaml

from zo_agent.core import scalar
from zo_field.analysis import paper
from zo_field.analysis.report import write_report
from zo_field.bag.reader import load_run
from zo_field.bag.recorder import EXIT_BAG_WRITE
from zo_field.launch import children, settle, shm, stacks, stall
from zo_field.launch import discovery as discovery_server
from zo_field.launch.forkserver import ForkedProcess, ForkServer
from zo_field.world.scenario import (
    Scenario,
    ScenarioError,
    apply_overrides,
    check_resources,
    locate,
    parse,
    read_document,
)
from zo_field.world.timing import realtime_document
from zo_msgs_py import environment, topics
from zo_msgs_py.status import STATUS_FILE, UNFED_AFTER, StatusReader, StatusWriter

#: Foxglove's default WebSocket port (zo_field.ros.live_view.DEFAULT_PORT, without importing
#: foxglove-sdk into the launcher).
LIVE_VIEW_PORT = 8765
DEFAULT_GRACE = 5.0
#: Starts of the whole system before the launcher gives up (``--start-attempts``).
DEFAULT_START_ATTEMPTS = 2
#: :meth:`Watch.run`'s result when the start failed: the nodes missed the start-up
#: deadline, or too many agents heard nothing of iteration 0.
START_FAILED = -1
#: The hub's start gate in the run folder (``--settle``, :mod:`.settle`).
START_GATE = "start_gate"
#: Seconds between two samples of the processes' CPU while the launcher waits for them to
#: settle: reading /proc for 130 processes costs a few ms.
SETTLE_SAMPLE_PERIOD = 0.25
#: The environment variables of the faults that tests inject (``ZO_FAULT_DEAF_AGENTS``,
#: :mod:`zo_msgs_py.runtime`): they hold for the system's first start only.
FAULT_PREFIX = "ZO_FAULT_"
#: How the name of every agent process begins (:func:`build_children`, :attr:`Child.is_agent`).
AGENT_PREFIX = "agent"


def without_faults(env: dict[str, str]) -> dict[str, str]:
    """``env`` without the injected faults' variables (:data:`FAULT_PREFIX`)."""
    return {k: v for k, v in env.items() if not k.startswith(FAULT_PREFIX)}


#: Domain ids the launcher picks from: 1–101 (0 is every ROS shell's default, and ids
#: above 101 put Fast DDS's unicast ports into Linux's ephemeral range).
DOMAIN_IDS = range(1, 102)


class DomainLock:
    """Holds one ROS_DOMAIN_ID for this process: an exclusive ``flock`` on a file per id
    in a directory every user of the machine shares. The kernel drops the lock when the
    process ends, however it ends, so a crashed run never keeps its id."""

    def __init__(self, directory: Path | None = None) -> None:
        self.directory = directory or Path(tempfile.gettempdir()) / "zo-formation-domains"
        self.domain: int | None = None
        self._file: IO[bytes] | None = None

    def _try(self, domain: int) -> bool:
        self.directory.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(OSError):
            self.directory.chmod(0o1777)  # shared by every user, like /tmp
        try:  # held open for the whole run
            f = open(self.directory / f"{domain}.lock", "a+b")
        except OSError:  # another user's lock file: that id is not ours to take
            return False
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            return False
        f.truncate(0)
        f.write(f"{os.getpid()}\n".encode())
        f.flush()
        self._file, self.domain = f, domain
        return True

    def acquire(self, domain: int | None = None) -> int:
        """Take ``domain``, or the first free id of :data:`DOMAIN_IDS` (starting from one
        derived from the PID, so that runs started together do not all try the same id).

        Raises:
            RuntimeError: If ``domain`` is held by another run, or every id is.
        """
        if domain is not None:
            if not self._try(domain):
                raise RuntimeError(f"ROS_DOMAIN_ID {domain} is in use by another run "
                                   f"(lock {self.directory / f'{domain}.lock'})")
            return domain
        ids = list(DOMAIN_IDS)
        start = os.getpid() % len(ids)
        for candidate in ids[start:] + ids[:start]:
            if self._try(candidate):
                return candidate
        raise RuntimeError(f"every ROS_DOMAIN_ID in {DOMAIN_IDS.start}..{DOMAIN_IDS.stop - 1} "
                           f"is in use by another run (locks in {self.directory})")

    def release(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def run_folder(runs: Path, name: str) -> Path:
    """Create and return ``runs/name``, or the first free ``runs/name-N``. Creating is the
    test, so two launchers started at the same moment never share a folder."""
    runs.mkdir(parents=True, exist_ok=True)
    out, n = runs / name, 2
    while True:
        try:
            out.mkdir()
            return out
        except FileExistsError:
            out = runs / f"{name}-{n}"
            n += 1


def node_parameters(sc: Scenario, scenario_path: Path, bag: Path, iterations: int,
                    command_timeout: float, neighbour_timeout: float = 2.0,
                    foxglove_port: int = -1, status_file: Path | None = None,
                    catch_up: bool = False, start_gate: Path | None = None) -> dict[str, Any]:
    """The standard ROS 2 parameters file content for every node of the run (a real-time
    run's scenario adds each agent's timing, and its command timeout is the scenario's;
    ``catch_up``: see :func:`catch_up_enabled`; ``start_gate``: the hub's, see
    :func:`settle_enabled`)."""
    rt = sc.realtime
    if rt.step_time is not None:
        command_timeout = rt.command_timeout
    out: dict[str, Any] = {
        "/" + topics.HUB_NODE: {"ros__parameters": {
            "scenario": str(scenario_path), "bag": str(bag), "iterations": iterations,
            "command_timeout": command_timeout, "foxglove_port": foxglove_port,
            "status_file": str(status_file or ""), "catch_up": catch_up,
            "start_gate": str(start_gate or "")}},
        # The field and the agents take time from their inputs' stamps, never from a clock:
        # without use_sim_time they do not subscribe /clock, n + 1 deliveries per iteration
        # fewer (the hub still publishes /clock for tools, RViz and bag replay).
        "/" + topics.FIELD_NODE: {"ros__parameters": {
            "scenario": str(scenario_path), "iterations": iterations, "use_sim_time": False,
            "catch_up": catch_up}},
    }
    for i in range(sc.n):
        c = sc.formation.displacements(i)
        params = {"agent_id": i, "neighbours": list(sc.formation.neighbours[i]),
                  "desired_displacements": [float(v) for v in c.reshape(-1)],
                  "dimension": sc.dimension, "dt": sc.dt, "use_sim_time": False,
                  "iterations": iterations, "agents": sc.n,
                  "neighbour_timeout": neighbour_timeout}
        params.update(sc.agent.values())
        if rt.step_time is not None:
            params.update({"rate": rt.rate_of(i), "jitter": rt.jitter,
                           "staleness": rt.staleness, "step_time": rt.step_time,
                           "input_delay": rt.input_delay, "input_loss": rt.input_loss,
                           "seed": sc.seed})
        out[topics.agent_node_fqn(i)] = {"ros__parameters": params}
    return out


def catch_up_enabled(choice: str, sc: Scenario, agents_per_process: int) -> bool:
    """Whether a run replaces an agent unfed in iteration 0 by one that catches up
    (``--catch-up``: ``on``, ``off``, or ``auto``: a lockstep run of at least
    :data:`stall.CATCH_UP_PROCESSES` node processes). The hub and the field then offer the
    agents' inputs transient local (:data:`zo_msgs_py.qos.LOCKSTEP_INPUTS`), which costs
    the lockstep about a tenth of its rate, so small runs, where no agent was ever seen
    deaf, do without."""
    if sc.is_realtime_run or choice == "off":
        return False
    return choice == "on" or node_processes(sc, agents_per_process) >= stall.CATCH_UP_PROCESSES


def settle_enabled(choice: str, sc: Scenario, agents_per_process: int) -> bool:
    """Whether iteration 0 of a run waits for DDS discovery to settle (``--settle``: ``on``,
    ``off``, or ``auto``: a lockstep run of at least :data:`settle.SETTLE_PROCESSES` node
    processes; :mod:`.settle`)."""
    if sc.is_realtime_run or choice == "off":
        return False
    return (choice == "on"
            or node_processes(sc, agents_per_process) >= settle.SETTLE_PROCESSES)


def node_processes(sc: Scenario, agents_per_process: int) -> int:
    """The run's node processes: the field, the hub and ⌈n / agents_per_process⌉ agents'."""
    return 2 + -(-sc.n // agents_per_process)


#: Node processes from which ``--transport auto`` sends topic data over UDP, with a
#: discovery server: 63 processes on 2 cores broke Fast DDS's shared-memory transport in
#: most starts, 9 never did, and UDP costs the 9-process default run about a tenth more CPU
#: (``zo_msgs_py/fastdds_udp.xml``). With simple discovery 63 processes over UDP did not
#: start in 60 s (twice, 2026-12-21: the hub and the field never finished creating their
#: endpoints), where over shared memory they started in 47.6 s, so that stays.
UDP_PROCESSES = 16


def transport_for(choice: str, sc: Scenario, agents_per_process: int,
                  discovery: str = "server") -> str:
    """The transport of a run's topic data (``--transport``: ``shm``, ``udp``, or ``auto``:
    ``udp`` from :data:`UDP_PROCESSES` node processes with ``--discovery server``)."""
    if choice != "auto":
        return choice
    large = node_processes(sc, agents_per_process) >= UDP_PROCESSES
    return "udp" if large and discovery == "server" else "shm"


def ros_env(domain_id: int, discovery: str, peers: str | None,
            executor: str = "events", transport: str = "shm") -> dict[str, str]:
    """The environment of every child: isolated DDS with the project's Fast DDS profile
    for ``transport`` (``shm`` or ``udp``, under localhost discovery only), the executor,
    unbuffered output, and no entry of another ROS install (:mod:`zo_msgs_py.environment`)."""
    env, _ = environment.clean(os.environ)
    env["ZO_EXECUTOR"] = executor
    env["ROS_DOMAIN_ID"] = str(domain_id)
    # ``server``: the launcher adds ROS_DISCOVERY_SERVER once its server runs; a server
    # variable of the caller's shell never reaches a node.
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST" if discovery == "server" else (
        discovery.upper())
    for var in (discovery_server.SERVER_VAR, discovery_server.SUPER_CLIENT_VAR):
        env.pop(var, None)
    if peers:
        env["ROS_STATIC_PEERS"] = peers
    else:
        env.pop("ROS_STATIC_PEERS", None)
    env["PYTHONUNBUFFERED"] = "1"
    env["RMW_IMPLEMENTATION"] = RMW_IMPLEMENTATION
    return environment.fastdds_profile(env, transport)[0]


#: The middleware of every run (the Fast DDS of the ROS 2 Jazzy wheels).
RMW_IMPLEMENTATION = "rmw_fastrtps_cpp"


def write_ros_env(folder: Path, env: dict[str, str]) -> Path:
    """``folder/ros_env.sh``: what a shell needs to attach the ros2 CLI to the run."""
    lines = ["# Attach the ros2 CLI (or RViz, rqt) of a ROS 2 Jazzy install to this run:",
             f"#   source {folder / 'ros_env.sh'} && ros2 topic list"]
    if discovery_server.SERVER_VAR in env:  # a tool sees the whole graph as a super client
        env = discovery_server.super_client_env(env, env[discovery_server.SERVER_VAR])
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION",
                "ROS_STATIC_PEERS", environment.FASTDDS_PROFILES_VAR, discovery_server.SERVER_VAR,
                discovery_server.SUPER_CLIENT_VAR):
        if key in env:
            lines.append(f"export {key}={shlex.quote(env[key])}")
        else:
            lines.append(f"unset {key}")
    path = folder / "ros_env.sh"
    path.write_text("\n".join(lines) + "\n")
    return path


@dataclass
class Child:
    """One node process."""

    name: str
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen[bytes] | ForkedProcess | None = None
    log: IO[bytes] | None = None
    respawns: int = 0
    #: Its CPU scheduling policy (:mod:`zo_field.launch.children`); a forked node has the
    #: fork server's.
    policy: str = children.DEFAULT_POLICY
    #: Its nice value (an agent process on a crowded host, :func:`children.agent_nice`).
    nice: int = 0
    #: The nodes it hosts whose readiness the hub waits for (fully qualified names).
    nodes: tuple[str, ...] = ()
    #: When it was last started (monotonic s), its restarts in start-up for a stall, its
    #: restarts during the run for silence (the field's, :meth:`Watch.restart_silent_field`),
    #: and whether it was replaced for an unfed agent (``--catch-up``, :mod:`.stall`).
    started_at: float = 0.0
    stall_restarts: int = 0
    silent_restarts: int = 0
    #: How many times it was replaced for an unfed agent, and when last (Unix s, as the
    #: hub's statuses say time).
    catch_ups: int = 0
    caught_up_at: float = 0.0
    #: Its participant's shared-memory ports (:func:`shm.lock_ports`) and UDP ports
    #: (:func:`shm.bound_ports`), noted once the run has begun and after each new start:
    #: should it die, both are kept from its successor (:meth:`Watch.respawn`).
    ports: tuple[int, ...] = ()
    udp_ports: tuple[int, ...] = ()

    @property
    def is_agent(self) -> bool:
        """Whether it hosts agents (``agent_<i>`` or ``agents_<i>-<j>``, :func:`build_children`)."""
        return self.name.startswith(AGENT_PREFIX)

    def start(self, env: dict[str, str], server: ForkServer | None = None,
              extra: Sequence[str] = ()) -> None:
        """Start (or restart) the node: a new interpreter, or forked by ``server``;
        ``extra``: options for this start only (the module's, before its own)."""
        self.started_at = time.monotonic()
        argv = [*self.argv[:3], *extra, *self.argv[3:]]  # [python, -m, module, args...]
        if server is not None:
            self.proc = server.spawn(argv[2], argv[3:], self.log_path, env, nice=self.nice)
            return
        if self.log is not None:
            self.log.close()
        self.log = open(self.log_path, "ab")  # appends across respawns
        self.proc = subprocess.Popen(argv, stdout=self.log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, env=env,
                                     preexec_fn=children.setup(self.policy, self.nice))

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def note_ports(self) -> None:
        """Note its participant's port numbers now (none if it is not alive)."""
        if self.proc is None or not self.alive():
            self.ports = self.udp_ports = ()
            return
        ports, udp = shm.participant_ports(self.proc.pid)
        self.ports, self.udp_ports = tuple(ports), tuple(udp)

    def signal(self, sig: int) -> None:
        if self.alive():
            assert self.proc is not None
            try:
                self.proc.send_signal(sig)
            except ProcessLookupError:
                pass

    def tail(self, lines: int = 20) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


@dataclass
class Launch:
    """A running system (see the module docstring)."""

    children: list[Child] = field(default_factory=list)
    interrupted: bool = False
    #: Agent processes that died and are left dead (--on-agent-death continue).
    lost: list[Child] = field(default_factory=list)

    def schedule(self, policy: str, agent_nice: int | None = None) -> None:
        """Put every node process under ``policy``, and every agent process at nice value
        ``agent_nice`` (None: :func:`children.agent_nice` of this many processes), the field
        and the hub at 0."""
        nice = children.agent_nice(len(self.children)) if agent_nice is None else agent_nice
        for c in self.children:
            c.policy = policy
            c.nice = nice if c.is_agent else 0

    def stop(self, grace: float = DEFAULT_GRACE) -> None:
        """SIGINT, then SIGTERM, then SIGKILL; waits for every child."""
        for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, 3.0), (signal.SIGKILL, 5.0)):
            for c in self.children:
                c.signal(sig)
            deadline = time.monotonic() + wait
            while time.monotonic() < deadline and any(c.alive() for c in self.children):
                time.sleep(0.05)
            if not any(c.alive() for c in self.children):
                break
        for c in self.children:
            if c.proc is not None:
                try:
                    c.proc.wait(timeout=5.0)
                except subprocess.TimeoutExpired:
                    pass
            if c.log is not None:
                c.log.close()


def build_children(sc: Scenario, folder: Path, params: Path,
                   agents_per_process: int) -> list[Child]:
    py = [sys.executable, "-m"]
    ros = ["--ros-args", "--params-file", str(params)]
    logs = folder / "logs"
    logs.mkdir()
    realtime = sc.is_realtime_run
    hub = "zo_field.ros.realtime_hub" if realtime else "zo_field.ros.hub"
    agent = "zo_agent.ros.realtime" if realtime else "zo_agent.ros.node"
    out = [Child("field", [*py, "zo_field.ros.field_node", *ros], logs / "field.log",
                 nodes=("/" + topics.FIELD_NODE,)),
           Child("hub", [*py, hub, *ros], logs / "hub.log")]
    ids = list(range(sc.n))
    for s in range(0, sc.n, agents_per_process):
        group = ids[s:s + agents_per_process]
        name = (f"{AGENT_PREFIX}_{group[0]}" if len(group) == 1
                else f"{AGENT_PREFIX}s_{group[0]}-{group[-1]}")
        out.append(Child(name, [*py, agent, "--ids", ",".join(map(str, group)), *ros],
                         logs / f"{name}.log",
                         nodes=tuple(topics.agent_node_fqn(i) for i in group)))
    return out


#: Free bytes under which a dead node's file system counts as full.
DISK_FULL_BYTES = 1 << 20


def _disk_full_note(folder: Path, child: Child, code: int | None) -> str:
    """What to tell when a node died because the run folder's disk filled up."""
    free = shutil.disk_usage(folder).free
    if code != EXIT_BAG_WRITE and free >= DISK_FULL_BYTES:
        return ""
    why = "the disk is full" if free < DISK_FULL_BYTES else "it could not write its bag"
    return (f"\nzo-launch: {why}: {free} bytes free under {folder} ({child.name} stopped "
            f"recording). The bag written so far is salvageable, on a disk with room: "
            f"zo-bag recover {folder / 'bag'} --out NEW_FOLDER")


def summarise(folder: Path) -> dict[str, Any]:
    """``zo-report`` of the run's bag, into the run folder (summary.json, figures)."""
    sc, run = load_run(folder / "bag")
    return write_report(sc, run, folder, title=f"{sc.name} (distributed)", bag=folder / "bag")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="zo-launch", description=__doc__.splitlines()[0])
    p.add_argument("scenario", nargs="?", default=None,
                   help="scenario YAML (default: the packaged default.yaml)")
    p.add_argument("--name", default=None, help="run name (default: the scenario's)")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"))
    p.add_argument("--iterations", type=int, default=0, help="override the iteration count")
    p.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep",
                   help="lockstep (default: exact, reproducible) or realtime (agents on their "
                        "own timers, the hub on the wall clock)")
    p.add_argument("--rate", type=float, default=None,
                   help="realtime: every agent's step rate in Hz (default: the scenario's "
                        "realtime.rate, 10)")
    p.add_argument("--duration", type=float, default=None,
                   help="realtime: seconds to run (default: the scenario's iterations × dt)")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID (default: one of this launcher's own)")
    p.add_argument("--discovery", choices=["localhost", "subnet", "system_default", "server"],
                   default="localhost",
                   help="ROS_AUTOMATIC_DISCOVERY_RANGE (default localhost), or server: a Fast "
                        "DDS discovery server on 127.0.0.1 for the run (for many processes)")
    p.add_argument("--peers", default=None, help="ROS_STATIC_PEERS for a multi-host run")
    p.add_argument("--agents-per-process", type=int, default=1)
    p.add_argument("--executor", choices=["events", "single"], default="events")
    p.add_argument("--scheduling", choices=list(children.POLICIES), default=None,
                   help="CPU scheduling policy of every node process: batch (SCHED_BATCH, no "
                        "preemption on wake-up: fewer wake-ups, more iterations per second) "
                        "or normal (SCHED_OTHER); default: batch in lockstep, normal in "
                        "real time")
    p.add_argument("--agent-nice", type=int, default=None, metavar="N",
                   help="nice value (0-19) of every agent process, the field and the hub "
                        f"at 0; default: {children.AGENT_NICE} beyond "
                        f"{children.DEMOTE_PER_CORE} node processes per core, else 0")
    p.add_argument("--fork-server", action="store_true",
                   help="fork every node from one interpreter that has imported them (each "
                        "stays its own process and DDS participant; starts many agents faster)")
    p.add_argument("--catch-up", choices=["auto", "on", "off"], default="auto",
                   help="replace an agent that hears nothing of iteration 0 by one that "
                        "catches up on its inputs (offered transient local); auto: with "
                        f"{stall.CATCH_UP_PROCESSES} node processes or more (default auto)")
    p.add_argument("--settle", choices=["auto", "on", "off"], default="auto",
                   help="once every node is ready, start iteration 0 only when the node "
                        "processes are quiet (DDS discovery has settled), at most "
                        f"{settle.SETTLE_MAX:.0f} s later; auto: with "
                        f"{settle.SETTLE_PROCESSES} node processes or more (default auto)")
    p.add_argument("--transport", choices=["auto", *environment.TRANSPORT_PROFILES],
                   default="auto",
                   help="how topic data travels between the node processes: shm (Fast DDS "
                        "shared memory) or udp (UDP on 127.0.0.1); auto: udp from "
                        f"{UDP_PROCESSES} node processes with --discovery server, where "
                        "shared memory fails under load (default auto; localhost and server "
                        "discovery only)")
    p.add_argument("--command-timeout", type=float, default=5.0,
                   help="seconds the hub waits for an agent's command before holding it")
    p.add_argument("--neighbour-timeout", type=float, default=2.0,
                   help="seconds an agent waits for a silent neighbour")
    p.add_argument("--startup-timeout", type=float, default=60.0,
                   help="seconds for every node to start and match its peers (default 60)")
    p.add_argument("--start-attempts", type=int, default=DEFAULT_START_ATTEMPTS,
                   help="starts of the whole system: when the nodes miss --startup-timeout "
                        "or too many agents hear nothing of iteration 0, every node is ended "
                        "and the system started anew, up to this many starts in all (default "
                        f"{DEFAULT_START_ATTEMPTS}; 1: never anew)")
    p.add_argument("--grace", type=float, default=DEFAULT_GRACE,
                   help="seconds between SIGINT and SIGTERM when stopping")
    p.add_argument("--no-report", action="store_true", help="skip summary.json and figures")
    p.add_argument("--on-agent-death", choices=["stop", "continue", "respawn"], default="stop",
                   help="what to do when an agent process dies (default stop)")
    p.add_argument("--respawn", action="store_true", help="same as --on-agent-death respawn")
    p.add_argument("--max-respawns", type=int, default=5)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one scenario value, e.g. --set algorithm.c=50 (repeatable)")
    p.add_argument("--foxglove", type=int, nargs="?", const=LIVE_VIEW_PORT, default=None,
                   metavar="PORT", help="serve the live topics to Foxglove on "
                   f"ws://127.0.0.1:PORT (default {LIVE_VIEW_PORT}; 0: any free port)")
    p.add_argument("--check", action="store_true",
                   help="validate the scenario and this machine's room for the run, then exit")
    return p


def _bad_argument(args: argparse.Namespace) -> str | None:
    """What is wrong with the command line, if anything."""
    checks = [
        (args.agents_per_process >= 1, f"--agents-per-process must be ≥ 1, got "
                                       f"{args.agents_per_process}"),
        (args.iterations >= 0, f"--iterations must be ≥ 0, got {args.iterations}"),
        (args.command_timeout > 0, f"--command-timeout must be > 0, got {args.command_timeout}"),
        (args.neighbour_timeout > 0,
         f"--neighbour-timeout must be > 0, got {args.neighbour_timeout}"),
        (args.foxglove is None or 0 <= args.foxglove <= 65535,
         f"--foxglove port must be in 0..65535, got {args.foxglove}"),
        (args.startup_timeout > 0, f"--startup-timeout must be > 0, got {args.startup_timeout}"),
        (args.start_attempts >= 1, f"--start-attempts must be ≥ 1, got {args.start_attempts}"),
        (args.max_respawns >= 0, f"--max-respawns must be ≥ 0, got {args.max_respawns}"),
        (args.agent_nice is None or not children.nice_problem(args.agent_nice),
         f"--agent-nice: {children.nice_problem(args.agent_nice)}"),
        (args.domain_id is None or 0 <= args.domain_id <= 232,
         f"--domain-id must be in 0..232, got {args.domain_id}"),
        (args.mode == "realtime" or (args.rate is None and args.duration is None),
         "--rate and --duration apply to --mode realtime only"),
        (args.mode == "lockstep" or not args.iterations,
         "--iterations applies to lockstep; a real-time run takes --duration"),
        (args.discovery != "server" or args.peers is None,
         "--peers applies to --discovery subnet or system_default, not server"),
    ]
    return next((msg for ok, msg in checks if not ok), None)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)

    def bad(msg: str) -> int:
        print(f"zo-launch: {msg}", file=sys.stderr)
        return 2

    problem = _bad_argument(args)
    if problem:
        return bad(problem)
    if args.respawn:
        args.on_agent_death = "respawn"
    args.scheduling = args.scheduling or children.DEFAULT_POLICIES[args.mode]
    src = locate(args.scenario)
    try:
        doc = apply_overrides(read_document(src), args.set)
        sc = parse(doc, source=str(src))
        if args.mode == "realtime":
            doc, sc = _realtime(args, doc, sc, str(src))
        iterations = args.iterations or sc.iterations
        check_resources(sc, iterations, bag_dir=args.runs_dir)
    except ScenarioError as exc:
        return bad(str(exc))
    if args.check:
        print(f"zo-launch: {src}: {sc.n} agents, {iterations} iterations: valid, and this "
              "machine has room for the run")
        return 0
    lock = DomainLock()
    try:
        domain = lock.acquire(args.domain_id)
    except RuntimeError as exc:
        return bad(str(exc))
    _clean_shm(domain)
    try:
        return _run(args, sc, doc if args.set or args.mode == "realtime" else src, iterations,
                    domain)
    finally:
        _clean_shm(domain)  # what its own killed nodes left
        lock.release()


def _clean_shm(domain: int) -> None:
    """Remove what killed processes left in shared memory (:func:`shm.clean_all`): the
    zombie ports of ``domain`` and of the host-wide range, which a node that opened one
    again would hear nothing on, and every zombie segment on this host, memory held until
    the host restarts; say what went."""
    done = shm.clean_all([shm.domain_ports(domain), shm.HOST_PORTS])
    what = [f"{len(done.ports)} port(s) {_ranges(done.ports)}"] if done.ports else []
    if done.segments:
        what.append(f"{done.segments} segment(s) ({done.freed / 2**20:.1f} MiB)")
    if done:
        print(f"zo-launch: removed zombie Fast DDS shared memory from {shm.SHM_DIR}, left by "
              f"processes that were killed: {' and '.join(what)}", flush=True)


def _ranges(ports: list[int]) -> str:
    """Sorted port numbers as runs: ``52411-52415, 7003``."""
    runs: list[list[int]] = []
    for p in sorted(ports):
        if runs and p - runs[-1][-1] <= 2:  # a participant's ports go in steps of 2
            runs[-1].append(p)
        else:
            runs.append([p])
    return ", ".join(str(r[0]) if len(r) == 1 else f"{r[0]}-{r[-1]}" for r in runs)


def _realtime(args: argparse.Namespace, doc: Any, sc: Scenario,
              source: str) -> tuple[dict[str, Any], Scenario]:
    """The derived document and scenario of a real-time run (:mod:`zo_field.world.timing`).

    Raises:
        ScenarioError: Naming ``--duration``, ``--rate`` or the scenario's problem.
    """
    duration = args.duration if args.duration is not None else sc.iterations * sc.dt
    try:
        derived = realtime_document(doc, sc.dt, sc.realtime, duration, args.rate)
    except ValueError as exc:
        raise ScenarioError(str(exc)) from exc
    return derived, parse(derived, source=f"{source} (real time)")


def _prepare(args: argparse.Namespace, sc: Scenario, src: Path | dict[str, Any],
             iterations: int) -> tuple[Path, Path]:
    """The run folder with the scenario as run and the parameters file of every node."""
    folder = run_folder(args.runs_dir, args.name or sc.name)
    scenario_copy = folder / "scenario.yaml"
    if isinstance(src, Path):
        shutil.copyfile(src, scenario_copy)
    else:  # what the nodes load and the bag carries: the scenario as run
        how = (f"real time ({args.duration or 'its'} s, derived: dt is the sensor tick)"
               if args.mode == "realtime" else "")
        scenario_copy.write_text(f"# the scenario with the overrides --set {args.set!r} "
                                 f"{how}\n" + yaml.safe_dump(src, sort_keys=False))
    params = folder / "params.yaml"
    params.write_text(yaml.safe_dump(node_parameters(
        sc, scenario_copy.resolve(), (folder / "bag").resolve(), iterations,
        args.command_timeout, args.neighbour_timeout,
        -1 if args.foxglove is None else args.foxglove,
        (folder / STATUS_FILE).resolve(),
        catch_up_enabled(args.catch_up, sc, args.agents_per_process),
        (folder / START_GATE).resolve() if settle_enabled(args.settle, sc,
                                                           args.agents_per_process) else None),
        sort_keys=False))
    return folder, params


def _announce(args: argparse.Namespace, sc: Scenario, launch: Launch, folder: Path,
              env: dict[str, str], iterations: int, domain: int, transport: str) -> None:
    foreign = environment.foreign_entries(os.environ)
    if foreign:
        print("zo-launch: another ROS install is sourced in this shell; its entries are left "
              f"out of every node's environment (and of this process's import path): "
              f"{environment.describe(foreign)}", file=sys.stderr, flush=True)
    note = environment.fastdds_profile(env, transport)[1]
    if note:
        print(f"zo-launch: {note}", file=sys.stderr, flush=True)
    local = env.get("ROS_AUTOMATIC_DISCOVERY_RANGE") == "LOCALHOST"
    attach = write_ros_env(folder, env)
    print(f"zo-launch: {sc.name}: {sc.n} agents, {iterations} iterations, "
          f"{len(launch.children)} processes (scheduling {args.scheduling}"
          f"{_event_threads(args.scheduling, env)}{_agents_nice(launch)}), topic data "
          f"over {transport if local else 'Fast DDS default transports'}, "
          f"ROS_DOMAIN_ID={domain}, output {folder}",
          flush=True)
    print(f"zo-launch: attach the ros2 CLI with: source {attach}", flush=True)
    if args.foxglove:
        print(f"zo-launch: live view for Foxglove on ws://127.0.0.1:{args.foxglove}", flush=True)


def _agents_nice(launch: Launch) -> str:
    """What the announcement says of the agent processes' nice value, if not 0."""
    nice = max((c.nice for c in launch.children), default=0)
    return f", agents at nice {nice}" if nice else ""


def _event_threads(policy: str, env: dict[str, str]) -> str:
    """What the announcement says of Fast DDS's event threads (:mod:`.children`)."""
    if policy != "batch":
        return ""
    kept = env.get(environment.EVENT_THREADS_VAR) == "keep"
    return ", DDS event threads " + ("kept under batch" if kept else "idle once started")


def _run(args: argparse.Namespace, sc: Scenario, src: Path | dict[str, Any], iterations: int,
         domain: int) -> int:
    """Start, watch and stop the run of ``main`` (its arguments already checked); ``src``
    is the scenario file, or the document with the ``--set`` overrides applied."""
    folder, params = _prepare(args, sc, src, iterations)
    launch = Launch(build_children(sc, folder, params, args.agents_per_process))
    launch.schedule(args.scheduling, args.agent_nice)
    transport = transport_for(args.transport, sc, args.agents_per_process, args.discovery)
    env = ros_env(domain, args.discovery, args.peers, args.executor, transport)
    for var, value in children.event_threads_env(len(launch.children)).items():
        env.setdefault(var, value)  # a value of the caller's shell stands
    env["ROS_LOG_DIR"] = str((folder / "logs" / "ros").resolve())  # rcl's own log files
    ds = None
    port = discovery_server.free_port() if args.discovery == "server" else 0
    if port:  # the nodes' address of the server, before either starts
        env = discovery_server.client_env(env, discovery_server.address(port))
    # The fork server imports and loads (about 2 s of CPU) while the discovery server starts.
    server = ForkServer(env, policy=args.scheduling) if args.fork_server else None
    if port:
        try:
            ds = discovery_server.DiscoveryServer(folder / "logs" / "discovery_server.log",
                                                  port=port)
        except discovery_server.DiscoveryServerError as exc:
            print(f"zo-launch: {exc}", file=sys.stderr, flush=True)
            if server is not None:
                server.close()
            return 1
        print(f"zo-launch: discovery server on {ds.address}", flush=True)

    def on_signal(signum: int, _frame: object) -> None:
        launch.interrupted = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    _announce(args, sc, launch, folder, env, iterations, domain, transport)
    t0 = time.monotonic()
    status = 1
    try:
        # On a fresh clone numba compiles the step once, here or in the fork server, not in
        # every agent.
        if server is None:
            scalar.warm_up()
            step_s = time.monotonic() - t0
        else:
            try:
                step_s = server.wait_prepared()["step_s"]
            except RuntimeError as exc:
                print(f"zo-launch: {exc}", file=sys.stderr, flush=True)
                return 1
        if step_s > 2.0:
            print(f"zo-launch: compiled the agents' step in {step_s:.1f} s (numba caches it "
                  "for later runs)", flush=True)
        for attempt in range(1, args.start_attempts + 1):
            if attempt > 1:  # an injected fault is the first start's only
                env = without_faults(env)
            for c in launch.children:
                c.start(env, server)
            _write_pids(folder, launch)
            reader = StatusReader(folder / STATUS_FILE)
            if attempt > 1:
                reader.skip()  # the failed start's events
            gate = folder / START_GATE if settle_enabled(args.settle, sc,
                                                         args.agents_per_process) else None
            status = Watch(args, launch, folder, env, reader, server=server,
                           attempt=attempt, transport=transport, gate=gate,
                           discovery_pid=ds.proc.pid if ds is not None else None).run()
            if status != START_FAILED or attempt == args.start_attempts:
                break
            try:
                ds = _start_anew(launch, folder, attempt + 1, args.start_attempts, args.grace,
                                 ds)
            except discovery_server.DiscoveryServerError as exc:
                print(f"zo-launch: {exc}", file=sys.stderr, flush=True)
                ds = None
                break
    finally:
        launch.stop(args.grace)
        if server is not None:
            server.close()
        if ds is not None:
            ds.stop()
        for s, h in old.items():
            signal.signal(s, h)
    status = 1 if status == START_FAILED else status
    wall = time.monotonic() - t0
    if status == 0 and not args.no_report:
        summary = summarise(folder)
        summary["wall_seconds"] = wall
        (folder / "summary.json").write_text(json.dumps(paper.clean_json(summary), indent=2))
        print(f"zo-launch: done in {wall:.1f} s: {summary['iterations']} iterations; steady "
              f"mean f−f* {summary['mean_error']:.4g}, mean ‖centroid − x*‖ "
              f"{summary['mean_centroid_distance']:.3g}, min distance "
              f"{summary['min_pairwise_distance']:.3g}, bound violations "
              f"{summary['bound_violations']}; {folder}/report.md, summary.json, figures, bag/",
              flush=True)
    elif status == 130:
        print(f"zo-launch: stopped; the bag in {folder / 'bag'} is closed", flush=True)
    return status


def _start_anew(launch: Launch, folder: Path, attempt: int, attempts: int, grace: float,
                ds: discovery_server.DiscoveryServer | None
                ) -> discovery_server.DiscoveryServer | None:
    """End every node of a start that failed (:data:`START_FAILED`), so that start
    ``attempt`` begins as a fresh one: their shared-memory ports are removed once they are
    gone (so nobody opens a dead listener's port, :mod:`.stall`), the discovery server (if
    any) is started anew on its address, the failed start's bag (at most iteration 0) goes
    to ``logs/``, and the status channel says ``retry``. Returns the discovery server."""
    ports = [p for c in launch.children if c.proc is not None
             for p in shm.lock_ports(c.proc.pid)]
    launch.stop(grace)
    shm.remove(ports)
    (folder / START_GATE).unlink(missing_ok=True)  # the new start waits for it anew
    bag = folder / "bag"
    aside = folder / "logs" / f"bag_of_start_{attempt - 1}"
    if bag.exists():
        bag.rename(aside)
    for c in launch.children:
        c.stall_restarts, c.silent_restarts, c.catch_ups = 0, 0, 0
    launch.lost = []
    print(f"\nzo-launch: starting every node anew (start {attempt}/{attempts}, "
          "--start-attempts)", flush=True)
    writer = StatusWriter(folder / STATUS_FILE)
    writer.write("retry", attempt=attempt, attempts=attempts)
    writer.close()
    if ds is None:
        return None
    ds.stop()
    return discovery_server.DiscoveryServer(folder / "logs" / f"discovery_server_{attempt}.log",
                                            ds.host, ds.port)


def _stopped(proc: subprocess.Popen[bytes] | ForkedProcess, grace: float) -> bool:
    """SIGINT ``proc`` and wait up to ``grace`` seconds; whether it ended."""
    with contextlib.suppress(ProcessLookupError):
        proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        return False
    return True


def _write_pids(folder: Path, launch: Launch) -> None:
    (folder / "pids.json").write_text(json.dumps(
        {c.name: c.proc.pid for c in launch.children if c.proc is not None}, indent=2))


@dataclass
class Watch:
    """The launcher's loop while the nodes run: deaths, start-up deadline, progress."""

    args: argparse.Namespace
    launch: Launch
    folder: Path
    env: dict[str, str]
    status: StatusReader
    server: ForkServer | None = None
    #: Which start of the whole system this is (``--start-attempts``).
    attempt: int = 1
    t0: float = field(default_factory=time.monotonic)
    tty: bool = field(default_factory=sys.stdout.isatty)
    #: Nodes stalled in start-up, from the hub's "waiting" statuses (:mod:`.stall`), and
    #: how many of the status events read so far it has seen.
    stalls: stall.StallWatch = field(init=False)
    seen: int = 0
    #: When the launcher last read a status of the hub's, and the hub's CPU seconds
    #: sampled since (:func:`stall.idle`), until the run starts.
    hub_heard_at: float = 0.0
    hub_cpu: list[tuple[float, float]] = field(default_factory=list)
    #: Whether every node process's ports have been noted (once the run has begun).
    ports_noted: bool = False
    #: The run's topic-data transport (:func:`transport_for`): a silent field is replaced
    #: only over shared memory (:meth:`restart_silent_field`).
    transport: str = "shm"
    #: The hub's start gate (``--settle``; None: none), the discovery server's pid if any,
    #: the wait for the processes to settle (:meth:`open_gate`) and its last sample.
    gate: Path | None = None
    discovery_pid: int | None = None
    settling: settle.Settle = field(default_factory=settle.Settle)
    sampled_at: float = float("-inf")

    def __post_init__(self) -> None:
        self.stalls = stall.StallWatch(frozenset(n for c in self.launch.children
                                                 for n in c.nodes))

    def run(self) -> int:
        """Until the hub ends the run (0), a node dies (1), start-up fails
        (:data:`START_FAILED`) or the launcher is interrupted (130)."""
        hub = self.launch.children[1]
        try:
            while True:
                if self.launch.interrupted:
                    print("\nzo-launch: interrupted; stopping every node", flush=True)
                    return 130
                dead = [c for c in self.launch.children if not c.alive()]
                if hub in dead and hub.proc is not None and hub.proc.returncode == 0:
                    return 0
                if self.fatal(self.handle_agent_deaths(dead)):
                    return 1
                if self.late() or (self.restart_stalled()
                                   and self.attempt < self.args.start_attempts):
                    return START_FAILED
                self.open_gate()
                self.show_progress()
                time.sleep(0.1)
        finally:
            if self.tty:
                print()

    def open_gate(self) -> None:
        """With a start gate, once the hub has said every node is ready: sample the CPU of
        every node process and of the discovery server, and make the gate file when they
        are quiet, or have not got so within :data:`settle.SETTLE_MAX` seconds
        (:mod:`.settle`)."""
        if (self.gate is None or self.gate.exists()
                or self.status.last("ready") is None):
            return
        now = time.monotonic()
        if now - self.sampled_at < SETTLE_SAMPLE_PERIOD:
            return
        self.sampled_at = now
        pids = [c.proc.pid for c in self.launch.children if c.proc is not None and c.alive()]
        if self.discovery_pid is not None:
            pids.append(self.discovery_pid)
        cpu = {pid: stall.process_cpu(pid) for pid in pids}
        self.settling.sample(now, {pid: s for pid, s in cpu.items() if s is not None})
        due = self.settling.due(now)
        if due is None:
            return
        why, used = due
        self.gate.touch()
        waited = now - (self.settling.since or now)
        if why == "quiet":
            text = (f"discovery has settled {waited:.1f} s after every node was ready (the "
                    f"node processes used {used:.2f} cores over the last "
                    f"{self.settling.window:g} s); iteration 0 starts")
        else:
            text = (f"the node processes did not get quiet within {waited:.0f} s after every "
                    f"node was ready ({used:.2f} cores over the last "
                    f"{self.settling.window:g} s); iteration 0 starts all the same")
        print(f"{chr(10) if self.tty else ''}zo-launch: {text}", flush=True)

    def handle_agent_deaths(self, dead: list[Child]) -> list[Child]:
        """Apply --on-agent-death to dead agents; returns the deaths that end the run."""
        revived = []
        for c in dead:
            if not c.is_agent or c in self.launch.lost:
                continue
            code = c.proc.returncode if c.proc is not None else None
            if self.args.on_agent_death == "continue":
                print(f"\nzo-launch: node {c.name} exited with status {code}; going on "
                      "without it", flush=True)
                self.launch.lost.append(c)
            elif self.args.on_agent_death == "respawn" and c.respawns < self.args.max_respawns:
                c.respawns += 1
                print(f"\nzo-launch: node {c.name} exited with status {code}; restarting it "
                      f"({c.respawns}/{self.args.max_respawns})", flush=True)
                self.respawn(c)
                revived.append(c)
        if revived:
            _write_pids(self.folder, self.launch)
        return [c for c in dead if c not in revived and c not in self.launch.lost]

    def fatal(self, dead: list[Child]) -> bool:
        if not dead:
            return False
        c = dead[0]
        code = c.proc.returncode if c.proc is not None else None
        print(f"\nzo-launch: node {c.name} exited with status {code}; stopping the run."
              f"{_disk_full_note(self.folder, c, code)}"
              f"\n--- last lines of {c.log_path} ---\n{c.tail()}", file=sys.stderr, flush=True)
        return True

    def restart_stalled(self) -> bool:
        """Before the run starts, restart the node processes whose nodes the hub has not
        heard for :data:`stall.STALL_AFTER` seconds while the start-up stood still (a
        participant stuck in Fast DDS, :mod:`zo_field.launch.stall`), each at most
        :data:`stall.MAX_STALL_RESTARTS` times; the start-up deadline still holds. In
        iteration 0, :meth:`replace_unfed`; during the run, :meth:`restart_silent_field`.
        Whether the start cannot be mended so: too many agents are unfed."""
        events = self.status.events
        if len(events) == self.seen:
            self.status.poll()
        now = time.monotonic()
        if len(events) > self.seen:
            self.hub_heard_at = now
        field_silent = None
        for e in events[self.seen:]:
            if e["event"] == "waiting" and "silent" in e:
                self.stalls.observe(now, e["silent"])
            elif e["event"] == "field_silent":
                field_silent = e
        self.seen = len(events)
        if field_silent is not None:
            self.restart_silent_field(field_silent)
        if self.status.last("started") is not None:
            if not self.ports_noted:
                self.ports_noted = True
                for c in self.launch.children:
                    c.note_ports()
            return self.replace_unfed()
        self.restart_stalled_hub(now)
        stalled = self.stalls.stalled(now)
        restarted: list[str] = []
        for c in self.launch.children:
            hit = sorted(stalled.intersection(c.nodes))
            if (not hit or not c.alive() or now - c.started_at < self.stalls.after
                    or c.stall_restarts >= stall.MAX_STALL_RESTARTS):
                continue
            c.stall_restarts += 1
            quiet = now - self.stalls.silent_since[hit[0]]
            print(f"\nzo-launch: the hub has not heard {', '.join(hit)} ({c.name}, pid "
                  f"{c.proc.pid if c.proc else '?'}) for {quiet:.0f} s while the start-up "
                  "stood still; restarting it "
                  f"({c.stall_restarts}/{stall.MAX_STALL_RESTARTS}): its DDS participant is "
                  "probably stuck (a Fast DDS 2.14 shared-memory deadlock, "
                  "eProsima/Fast-DDS#6485; zo_field.launch.stall)", flush=True)
            self.replace(c)
            restarted += c.nodes
        if restarted:
            self.stalls.restarted(restarted, time.monotonic())
            _write_pids(self.folder, self.launch)
        return False

    def replace_unfed(self) -> bool:
        """In iteration 0, replace the agent processes the hub finds unfed (alive, yet
        without a command: a participant that hears nothing, :mod:`.stall`) by ones that
        catch up on its inputs (``--catch-up``), each once, and only if few are
        (:func:`stall.catch_up_restarts`). Whether too many are: then, if the start can
        still be made anew (``--start-attempts``), it says so and the caller does it."""
        last, progress = self.status.last("unfed"), self.status.last("progress")
        if last is None or (progress is not None and progress["k"] > 0):
            return False  # nobody unfed, or iteration 0 is over
        agents = {c.name: c for c in self.launch.children if c.is_agent}
        hosts = {n: c.nodes for n, c in agents.items()}
        replaced = {n: (c.catch_ups, c.caught_up_at) for n, c in agents.items() if c.catch_ups}
        if stall.beyond_replacement(last["nodes"], hosts, replaced):
            if self.attempt < self.args.start_attempts:
                print(f"\nzo-launch: {len(last['nodes'])} agents sent no command of iteration "
                      f"0 within {UNFED_AFTER:g} s yet still say their start-up status, too "
                      "many to replace one by one: what feeds them (the hub or the field) most "
                      "likely hears or sends nothing; starting the system anew", flush=True)
            return True
        todo = stall.catch_up_restarts(last["nodes"], hosts, replaced)
        again = stall.catch_up_again(last["nodes"], hosts, replaced, last["time"])
        for name in todo + again:
            c = agents[name]
            if not c.alive() or c.proc is None:
                continue
            hit = ", ".join(sorted(set(last["nodes"]).intersection(c.nodes)))
            if c.catch_ups == 0:
                print(f"\nzo-launch: {hit} ({c.name}, pid {c.proc.pid}) sent no command of "
                      f"iteration 0 within {UNFED_AFTER:g} s yet still says its start-up "
                      "status; replacing it by one that catches up on the iteration's inputs "
                      "(--catch-up): its DDS participant most likely hears nothing (a Fast DDS "
                      "2.14 shared-memory port re-created under it; zo_field.launch.stall)",
                      flush=True)
                env = self.env
            else:
                print(f"\nzo-launch: {hit} ({c.name}), replaced {time.time() - c.caught_up_at:.0f} "
                      "s ago, still sent no command of iteration 0; replacing it once more "
                      f"({c.catch_ups + 1}/{stall.MAX_CATCH_UPS}). It was "
                      f"{stacks.describe(c.proc.pid, c.log_path)}", flush=True)
                # An injected fault holds for the first replacement at most.
                env = without_faults(self.env)
            c.catch_ups += 1
            c.caught_up_at = time.time()
            self.replace(c, extra=["--catch-up"], graceful=True, env=env)
        if todo or again:
            _write_pids(self.folder, self.launch)
        return False

    def restart_silent_field(self, event: dict[str, Any]) -> None:
        """During the run, restart the field's process when the hub says the field has
        answered nothing for :data:`zo_msgs_py.status.FIELD_SILENT_AFTER` seconds
        (``field_silent``) while the process lives: its participant is most likely stuck
        (seen once: four runs started together on a slowed host, and in one of them, from
        the moment the others' agents started, no agent was fed again). The new field
        answers the next poses the hub sends (they come at least every command timeout,
        every agent being held), and so the agents step again; the held iterations stay
        held. The stuck process is killed as in start-up (:meth:`replace`); at most
        :data:`stall.MAX_STALL_RESTARTS` times during the run (its restarts in start-up
        are counted apart). Only over shared memory, where that fault lives: over UDP the
        launcher says the field is silent and waits for it."""
        c = next(c for c in self.launch.children if c.name == "field")
        if not c.alive():
            return  # a dead field ends the run (fatal)
        if self.transport != "shm":
            # The fault a restart mends is the shared-memory transport's. Over UDP a field
            # that falls silent is late (its datagrams lost on 2 busy cores, repaired at
            # its writers' next heartbeats), and a new one would have to discover every
            # process anew: in a start of 127 agents as 129 processes (2026-12-22) the field
            # was replaced in iteration 7 and its replacement never heard in the 3 minutes
            # left. The hub goes on sending the poses; the field answers when it can.
            print(f"\nzo-launch: the field (pid {c.proc.pid if c.proc else '?'}) has "
                  f"answered no pose for {event['seconds']:g} s in iteration {event['k']}, "
                  f"though its process lives; not restarting it: its topic data go over "
                  f"{self.transport.upper()}, where the stuck participant a restart mends "
                  "(eProsima/Fast-DDS#6485, shared memory) does not occur, and a new field "
                  "would have to discover every node anew; waiting for it", flush=True)
            return
        if c.silent_restarts >= stall.MAX_STALL_RESTARTS:
            print(f"\nzo-launch: the field (pid {c.proc.pid if c.proc else '?'}) has answered "
                  f"nothing for {event['seconds']:g} s again; not restarting it: it was "
                  f"restarted {c.silent_restarts} times already", flush=True)
            return
        c.silent_restarts += 1
        print(f"\nzo-launch: the field (pid {c.proc.pid if c.proc else '?'}) has answered no "
              f"pose for {event['seconds']:g} s in iteration {event['k']}, though its process "
              f"lives; restarting it ({c.silent_restarts}/{stall.MAX_STALL_RESTARTS}): its DDS "
              "participant is probably stuck (a Fast DDS 2.14 shared-memory deadlock, "
              "eProsima/Fast-DDS#6485; zo_field.launch.stall)", flush=True)
        self.replace(c)
        _write_pids(self.folder, self.launch)

    def restart_stalled_hub(self, now: float) -> None:
        """Restart the hub if it has said nothing for :data:`stall.STALL_AFTER` seconds and
        used no CPU meanwhile (stuck in Fast DDS before its first status); its bag so far,
        made before the run's first message, goes to ``logs/``."""
        hub = self.launch.children[1]
        cpu = stall.process_cpu(hub.proc.pid) if hub.proc is not None else None
        if cpu is None:
            return
        self.hub_cpu = [s for s in self.hub_cpu if s[0] >= now - 2 * stall.STALL_AFTER]
        self.hub_cpu.append((now, cpu))
        quiet = now - max(hub.started_at, self.hub_heard_at)
        if (quiet < stall.STALL_AFTER or not stall.idle(self.hub_cpu, now)
                or hub.stall_restarts >= stall.MAX_STALL_RESTARTS):
            return
        hub.stall_restarts += 1
        pid = hub.proc.pid if hub.proc is not None else 0
        print(f"\nzo-launch: the hub (pid {pid}) has said nothing for {quiet:.0f} s and used "
              f"no CPU; restarting it ({hub.stall_restarts}/{stall.MAX_STALL_RESTARTS}): its DDS "
              "participant is probably stuck (a Fast DDS 2.14 shared-memory deadlock, "
              "eProsima/Fast-DDS#6485; zo_field.launch.stall)", flush=True)
        self.replace(hub, before_start=lambda: self._set_bag_aside(pid))
        self.hub_cpu = []
        self.stalls.restarted((), time.monotonic())
        _write_pids(self.folder, self.launch)

    def _set_bag_aside(self, pid: int) -> None:
        bag = self.folder / "bag"
        if bag.exists():
            bag.rename(self.folder / "logs" / f"bag_of_stalled_hub_{pid}")

    def replace(self, c: Child, before_start: Callable[[], None] | None = None,
                extra: Sequence[str] = (), graceful: bool = False,
                env: dict[str, str] | None = None) -> None:
        """Start ``c`` anew (with ``extra`` options), then end the old process once the
        new one has its participant: the new one then cannot get the old one's port
        numbers, which other processes still have open. A stalled process is killed (its
        participant may be stuck, so no clean stop). With ``graceful`` (a deaf one, whose
        sending still works) it is stopped with SIGINT first: its participant then says it
        is leaving, and nobody goes on writing into its ports, which a killed listener
        leaves to their watchdog (seen once: the hub deadlocked in Fast DDS's port recovery,
        eProsima/Fast-DDS#6485, after two deaf agents were killed). SIGKILL follows after
        :data:`DEFAULT_GRACE` seconds. The old process's shared-memory ports go with it
        (:func:`shm.release`, :func:`shm.remove`). ``env``: the new process's environment,
        if not the run's."""
        old = c.proc
        ports = shm.lock_ports(old.pid) if old is not None else []
        if before_start is not None:
            before_start()
        try:
            c.start(self.env if env is None else env, self.server, extra)
            self.await_participant(c)
        finally:
            if old is not None:
                if not (graceful and _stopped(old, DEFAULT_GRACE)):
                    shm.release(ports)
                    with contextlib.suppress(ProcessLookupError):
                        old.send_signal(signal.SIGKILL)
                    with contextlib.suppress(subprocess.TimeoutExpired):
                        old.wait(timeout=5.0)
                shm.remove(ports)
        if self.ports_noted:
            c.note_ports()

    def respawn(self, c: Child) -> None:
        """Start the process of a node that died anew (``--on-agent-death respawn``): the
        dead one's port numbers are kept from the new one until its participant exists,
        its UDP ports (:func:`shm.reserved`) and its shared-memory ports
        (:func:`shm.held`), so that it cannot take a shared-memory port that its peers
        still have open as the dead one's; then every file of those goes."""
        with shm.reserved(c.udp_ports), shm.held(c.ports):
            c.start(self.env, self.server)
            self.await_participant(c)
        c.note_ports()

    def await_participant(self, c: Child) -> None:
        """Wait until ``c``'s new process says ``started`` (its participant exists), dies,
        or :data:`stall.REPLACEMENT_WAIT` seconds pass, or the launcher is interrupted."""
        new = c.proc.pid if c.proc is not None else None
        deadline = time.monotonic() + stall.REPLACEMENT_WAIT
        while (new is not None and c.alive() and not self.launch.interrupted
               and time.monotonic() < deadline
               and f"started (pid {new})" not in c.tail(200)):
            time.sleep(0.05)
        if new is not None and c.alive() and time.monotonic() >= deadline:
            print(f"\nzo-launch: the new {c.name} did not say it started within "
                  f"{stall.REPLACEMENT_WAIT:g} s; {stacks.describe(new, c.log_path)}",
                  flush=True)

    def late(self) -> bool:
        """Whether the nodes missed the start-up deadline (said so)."""
        self.status.poll()
        if self.status.last("started") is not None:
            return False
        # Once every node is ready, iteration 0 may still wait for the processes to settle
        # (open_gate), at most that much longer.
        extra = self.settling.longest if self.status.last("ready") is not None else 0.0
        if time.monotonic() - self.t0 <= self.args.startup_timeout + extra:
            return False
        waiting = self.status.last("waiting")
        then = ("starting the system anew" if self.attempt < self.args.start_attempts
                else "stopping the run")
        print(f"\nzo-launch: the nodes did not all start within "
              f"{self.args.startup_timeout:g} s (--startup-timeout, start {self.attempt}/"
              f"{self.args.start_attempts}); {then}. "
              f"Not ready: {waiting['waiting_for'] if waiting else 'no node heard yet'}"
              f"{self.describe_silent(waiting)}", file=sys.stderr, flush=True)
        return True

    def describe_silent(self, waiting: dict[str, Any] | None) -> str:
        """What the processes of the nodes the hub does not hear are doing (all of the
        hub's, if it said nothing yet), one line each (:func:`stacks.describe`)."""
        silent = set(waiting.get("silent", ())) if waiting else set()
        hub = self.launch.children[1]
        lines = []
        for c in self.launch.children:
            if (c.alive() and c.proc is not None
                    and (silent.intersection(c.nodes) or (waiting is None and c is hub))):
                lines.append(f"\n  {c.name}: {stacks.describe(c.proc.pid, c.log_path)}")
        return "".join(lines)

    def show_progress(self) -> None:
        last = self.status.last("progress")
        if last is None or not self.tty:
            return
        err = last["centroid_error"]
        line = (f"iteration {last['k']}/{last['iterations']}  {last['ips']:.0f} it/s  "
                f"‖centroid − x*‖ = {'–' if err is None else f'{err:.4g}'}  "
                f"held {last['held']}")
        print("\r" + line.ljust(78), end="", flush=True)


if __name__ == "__main__":
    sys.exit(main())
