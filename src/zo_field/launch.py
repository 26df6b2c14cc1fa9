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
* refuses before anything starts a run the machine has no memory or disk for, and says
  so if the disk fills up during the run (the hub exits with ``EXIT_BAG_WRITE``);
* shows progress on a terminal (iteration, iterations per second, tracking error);
* stops every child cleanly: SIGINT, then SIGTERM, then SIGKILL after a grace period, on
  Ctrl-C, SIGTERM, the end of the run, or when a node dies (then it exits 1 and prints the
  node's name and the tail of its log). Children get SIGKILL if the launcher itself dies
  (``PR_SET_PDEATHSIG``), so no orphan is left.
* ``--agents-per-process K`` hosts K agent nodes per process (one executor), same topics.
* ``--on-agent-death stop|continue|respawn``: when an agent process dies the run stops
  (default), goes on without it (the hub holds it in place, its neighbours use what they
  still hear), or restarts it (``--respawn`` for short; at most ``--max-respawns`` times
  each) so that it rejoins at the current iteration from the hub's pose. When the field or
  the hub dies the run always stops.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import fcntl
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import yaml

from zo_agent.node import agent_parameters
from zo_field import paper
from zo_field.bagdata import load_run
from zo_field.recorder import EXIT_BAG_WRITE
from zo_field.report import write_report
from zo_field.scenario import (
    Scenario,
    ScenarioError,
    apply_overrides,
    check_resources,
    parse,
    read_document,
)
from zo_msgs_py import environment, topics

#: Foxglove's default WebSocket port (zo_field.live_view.DEFAULT_PORT, without importing
#: foxglove-sdk into the launcher).
LIVE_VIEW_PORT = 8765
PROGRESS_RE = re.compile(r"PROGRESS k=(\d+) K=(\d+) ips=([\d.]+) err=(\S+) held=(\d+)")
#: What the hub logs when iteration 0 starts, and while it waits for nodes before that.
STARTED = "ready; iteration 0"
WAITING_RE = re.compile(r"waiting for: (.*)")
DEFAULT_GRACE = 5.0
_PR_SET_PDEATHSIG = 1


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
                    foxglove_port: int = -1) -> dict[str, Any]:
    """The standard ROS 2 parameters file content for every node of the run."""
    out: dict[str, Any] = {
        "/" + topics.HUB_NODE: {"ros__parameters": {
            "scenario": str(scenario_path), "bag": str(bag), "iterations": iterations,
            "command_timeout": command_timeout, "foxglove_port": foxglove_port}},
        "/" + topics.FIELD_NODE: {"ros__parameters": {
            "scenario": str(scenario_path), "iterations": iterations, "use_sim_time": True}},
    }
    for i in range(sc.n):
        c = sc.formation.displacements(i)
        params = {"agent_id": i, "neighbours": list(sc.formation.neighbours[i]),
                  "desired_displacements": [float(v) for v in c.reshape(-1)],
                  "dimension": sc.dimension, "dt": sc.dt, "use_sim_time": True,
                  "iterations": iterations, "agents": sc.n,
                  "neighbour_timeout": neighbour_timeout}
        params.update(agent_parameters(sc.agent))
        out[topics.agent_node_fqn(i)] = {"ros__parameters": params}
    return out


def ros_env(domain_id: int, discovery: str, peers: str | None,
            executor: str = "events") -> dict[str, str]:
    """The environment of every child: isolated DDS, the executor, unbuffered output, and
    no entry of another ROS install (:mod:`zo_msgs_py.environment`)."""
    env, _ = environment.clean(os.environ)
    env["ZO_EXECUTOR"] = executor
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = discovery.upper()
    if peers:
        env["ROS_STATIC_PEERS"] = peers
    else:
        env.pop("ROS_STATIC_PEERS", None)
    env["PYTHONUNBUFFERED"] = "1"
    env["RMW_IMPLEMENTATION"] = RMW_IMPLEMENTATION
    return env


#: The middleware of every run (the Fast DDS of the ROS 2 Jazzy wheels).
RMW_IMPLEMENTATION = "rmw_fastrtps_cpp"


def write_ros_env(folder: Path, env: dict[str, str]) -> Path:
    """``folder/ros_env.sh``: what a shell needs to attach the ros2 CLI to the run."""
    lines = ["# Attach the ros2 CLI (or RViz, rqt) of a ROS 2 Jazzy install to this run:",
             f"#   source {folder / 'ros_env.sh'} && ros2 topic list"]
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION",
                "ROS_STATIC_PEERS"):
        if key in env:
            lines.append(f"export {key}={shlex.quote(env[key])}")
        else:
            lines.append(f"unset {key}")
    path = folder / "ros_env.sh"
    path.write_text("\n".join(lines) + "\n")
    return path


def _die_with_parent() -> None:  # runs in the child between fork and exec
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    except OSError:
        pass


@dataclass
class Child:
    """One node process."""

    name: str
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen[bytes] | None = None
    log: IO[bytes] | None = None
    respawns: int = 0

    def start(self, env: dict[str, str]) -> None:
        if self.log is not None:
            self.log.close()
        self.log = open(self.log_path, "ab")  # appends across respawns
        self.proc = subprocess.Popen(self.argv, stdout=self.log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, env=env, start_new_session=True,
                                     preexec_fn=_die_with_parent)

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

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
    out = [Child("field", [*py, "zo_field.field_node", *ros], logs / "field.log"),
           Child("hub", [*py, "zo_field.hub", *ros], logs / "hub.log")]
    ids = list(range(sc.n))
    for s in range(0, sc.n, agents_per_process):
        group = ids[s:s + agents_per_process]
        name = f"agent_{group[0]}" if len(group) == 1 else f"agents_{group[0]}-{group[-1]}"
        out.append(Child(name, [*py, "zo_agent.node", "--ids", ",".join(map(str, group)), *ros],
                         logs / f"{name}.log"))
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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="zo-launch", description=__doc__.splitlines()[0])
    p.add_argument("scenario", nargs="?", default=None,
                   help="scenario YAML (default: the packaged default.yaml)")
    p.add_argument("--name", default=None, help="run name (default: the scenario's)")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"))
    p.add_argument("--iterations", type=int, default=0, help="override the iteration count")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID (default: one of this launcher's own)")
    p.add_argument("--discovery", choices=["localhost", "subnet", "system_default"],
                   default="localhost", help="ROS_AUTOMATIC_DISCOVERY_RANGE (default localhost)")
    p.add_argument("--peers", default=None, help="ROS_STATIC_PEERS for a multi-host run")
    p.add_argument("--agents-per-process", type=int, default=1)
    p.add_argument("--executor", choices=["events", "single"], default="events")
    p.add_argument("--command-timeout", type=float, default=5.0,
                   help="seconds the hub waits for an agent's command before holding it")
    p.add_argument("--neighbour-timeout", type=float, default=2.0,
                   help="seconds an agent waits for a silent neighbour")
    p.add_argument("--startup-timeout", type=float, default=60.0,
                   help="seconds for every node to start and match its peers (default 60)")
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
    args = p.parse_args(argv)

    def bad(msg: str) -> int:
        print(f"zo-launch: {msg}", file=sys.stderr)
        return 2

    if args.agents_per_process < 1:
        return bad(f"--agents-per-process must be ≥ 1, got {args.agents_per_process}")
    if args.iterations < 0:
        return bad(f"--iterations must be ≥ 0, got {args.iterations}")
    if not args.command_timeout > 0:
        return bad(f"--command-timeout must be > 0, got {args.command_timeout}")
    if not args.neighbour_timeout > 0:
        return bad(f"--neighbour-timeout must be > 0, got {args.neighbour_timeout}")
    if args.foxglove is not None and not 0 <= args.foxglove <= 65535:
        return bad(f"--foxglove port must be in 0..65535, got {args.foxglove}")
    if not args.startup_timeout > 0:
        return bad(f"--startup-timeout must be > 0, got {args.startup_timeout}")
    if args.respawn:
        args.on_agent_death = "respawn"
    if args.max_respawns < 0:
        return bad(f"--max-respawns must be ≥ 0, got {args.max_respawns}")
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        return bad(f"--domain-id must be in 0..232, got {args.domain_id}")
    src = Path(args.scenario) if args.scenario else None
    try:
        from zo_field.scenario import builtin
        src = src or builtin("default")
        doc = apply_overrides(read_document(src), args.set)
        sc = parse(doc, source=str(src))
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
    try:
        return _run(args, sc, doc if args.set else src, iterations, domain)
    finally:
        lock.release()


def _run(args: argparse.Namespace, sc: Scenario, src: Path | dict[str, Any], iterations: int,
         domain: int) -> int:
    """Start, watch and stop the run of ``main`` (its arguments already checked); ``src``
    is the scenario file, or the document with the ``--set`` overrides applied."""
    folder = run_folder(args.runs_dir, args.name or sc.name)
    scenario_copy = folder / "scenario.yaml"
    if isinstance(src, Path):
        shutil.copyfile(src, scenario_copy)
    else:  # what the nodes load and the bag carries: the scenario as run
        scenario_copy.write_text(f"# the scenario with the overrides --set {args.set!r}\n"
                                 + yaml.safe_dump(src, sort_keys=False))
    params = folder / "params.yaml"
    params.write_text(yaml.safe_dump(node_parameters(sc, scenario_copy.resolve(),
                                                     (folder / "bag").resolve(), iterations,
                                                     args.command_timeout,
                                                     args.neighbour_timeout,
                                                     -1 if args.foxglove is None
                                                     else args.foxglove), sort_keys=False))
    launch = Launch(build_children(sc, folder, params, args.agents_per_process))
    env = ros_env(domain, args.discovery, args.peers, args.executor)
    env["ROS_LOG_DIR"] = str((folder / "logs" / "ros").resolve())  # rcl's own log files

    def on_signal(signum: int, _frame: object) -> None:
        launch.interrupted = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    tty = sys.stdout.isatty()
    foreign = environment.foreign_entries(os.environ)
    if foreign:
        print("zo-launch: another ROS install is sourced in this shell; its entries are left "
              f"out of every node's environment (and of this process's import path): "
              f"{environment.describe(foreign)}", file=sys.stderr, flush=True)
    attach = write_ros_env(folder, env)
    print(f"zo-launch: {sc.name}: {sc.n} agents, {iterations} iterations, "
          f"{len(launch.children)} processes, ROS_DOMAIN_ID={domain}, output {folder}",
          flush=True)
    print(f"zo-launch: attach the ros2 CLI with: source {attach}", flush=True)
    if args.foxglove:
        print(f"zo-launch: live view for Foxglove on ws://127.0.0.1:{args.foxglove}", flush=True)
    status = 0
    hub = launch.children[1]
    t0 = time.monotonic()
    try:
        for c in launch.children:
            c.start(env)
        (folder / "pids.json").write_text(json.dumps(
            {c.name: c.proc.pid for c in launch.children if c.proc is not None}, indent=2))
        seen = 0
        last = ""
        started = False
        while True:
            if launch.interrupted:
                print("\nzo-launch: interrupted; stopping every node", flush=True)
                status = 130
                break
            dead = [c for c in launch.children if not c.alive()]
            if hub in dead and hub.proc is not None and hub.proc.returncode == 0:
                break
            revived = []
            for c in dead:
                if not c.name.startswith("agent") or c in launch.lost:
                    continue
                if args.on_agent_death == "continue":
                    code = c.proc.returncode if c.proc is not None else None
                    print(f"\nzo-launch: node {c.name} exited with status {code}; going on "
                          "without it", flush=True)
                    launch.lost.append(c)
                elif args.on_agent_death == "respawn" and c.respawns < args.max_respawns:
                    code = c.proc.returncode if c.proc is not None else None
                    c.respawns += 1
                    print(f"\nzo-launch: node {c.name} exited with status {code}; restarting it "
                          f"({c.respawns}/{args.max_respawns})", flush=True)
                    c.start(env)
                    revived.append(c)
            if revived:
                (folder / "pids.json").write_text(json.dumps(
                    {c.name: c.proc.pid for c in launch.children if c.proc is not None},
                    indent=2))
                dead = [c for c in dead if c not in revived]
            dead = [c for c in dead if c not in launch.lost]
            if dead:
                c = dead[0]
                code = c.proc.returncode if c.proc is not None else None
                print(f"\nzo-launch: node {c.name} exited with status {code}; stopping the run."
                      f"{_disk_full_note(folder, c, code)}"
                      f"\n--- last lines of {c.log_path} ---\n{c.tail()}", file=sys.stderr,
                      flush=True)
                status = 1
                break
            text = hub.log_path.read_text(errors="replace") if hub.log_path.exists() else ""
            if not started:
                started = STARTED in text
                if not started and time.monotonic() - t0 > args.startup_timeout:
                    waiting = WAITING_RE.findall(text)
                    print(f"\nzo-launch: the nodes did not all start within "
                          f"{args.startup_timeout:g} s (--startup-timeout); stopping the run. "
                          f"Not ready: {waiting[-1] if waiting else 'no node heard yet'}",
                          file=sys.stderr, flush=True)
                    status = 1
                    break
            if len(text) > seen:
                found = PROGRESS_RE.findall(text[seen:])
                seen = len(text)
                if found:
                    k, big_k, ips, err, held = found[-1]
                    last = (f"iteration {k}/{big_k}  {float(ips):.0f} it/s  "
                            f"‖centroid − x*‖ = {err}  held {held}")
                    if tty:
                        print("\r" + last.ljust(78), end="", flush=True)
            time.sleep(0.1)
    finally:
        launch.stop(args.grace)
        for s, h in old.items():
            signal.signal(s, h)
    wall = time.monotonic() - t0
    if tty:
        print()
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


if __name__ == "__main__":
    sys.exit(main())
