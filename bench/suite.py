"""Benchmarks: the middleware's limit, lockstep rate, scale, recording, simulator, tracking.

``python -m bench [--quick] [--out docs/benchmarks.md]`` runs everything on this
machine and writes the figures, with the machine's description, as Markdown. Benchmarks
print figures; nothing here passes or fails on a time.

Every process gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, a ``ROS_DOMAIN_ID`` of
the benchmark's own and, as every node of a run, the project's Fast DDS profile
(:func:`zo_msgs_py.environment.fastdds_profile`), so the graph alone and the ring use the
middleware as the lockstep does.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import functools
import json
import math
import os
import platform
import pstats
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from mcap.reader import make_reader

from bench import interleave
from zo_field import sim
from zo_field.analysis import paper
from zo_field.launch import children, settle
from zo_field.launch.launcher import transport_for
from zo_field.world import scenario
from zo_msgs_py import environment, topics
from zo_msgs_py.status import STATUS_FILE, StatusReader

DOMAIN = 200 + os.getpid() % 30
#: Lockstep rate as a fraction of the 3-process ring rate, the first goal set for it.
GOAL = 0.12
#: Iterations of each run of the graph alone and of the lockstep compared with it: the same
#: count, so that both pay their first, slower second alike (in three lockstep runs of 3000
#: iterations on 2026-12-21 the first second went at 0.75–0.85 of the rest; until then the
#: lockstep ran 600 iterations against the graph's 2000, and that second weighed three
#: times as much in its rate). 2000 since the codecs' struct CDR (2026-12-24): the graph
#: alone then did 1000 in 2.7 s, which left three samples of its processes (every 0.5 s)
#: over the middle of its run.
GRAPH_ITERATIONS = 2000
#: Iterations of each of the three graphs of :func:`interleaved`: about 40 cycles of turns
#: in the span in which all three step (37 to 42 in the four runs of 2026-12-24 with the
#: graphs waiting at iteration 0 for the turns).
INTERLEAVED_ITERATIONS = 3000
#: The signal that starts :mod:`bench.profiled`'s profiler in a node (not the nodes' own
#: stack-dump signal, ``zo_msgs_py.runtime.STACK_SIGNAL``).
PROFILE_SIGNAL = signal.SIGUSR2
DEFAULT_DOC: dict[str, Any] = yaml.safe_load(scenario.builtin("default").read_text())


#: The project root, on the probes' import path (the benchmarks are not installed).
ROOT = Path(__file__).resolve().parent.parent


def _env(**extra: str) -> dict[str, str]:
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1", PYTHONPATH=path, **extra)
    return environment.fastdds_profile(env)[0]


def host_speed(repeat: int = 3) -> float:
    """Seconds of a fixed pure-Python loop (5 million additions), the best of ``repeat``:
    how fast this host runs Python now, to set beside the bench's figures."""
    best = math.inf
    for _ in range(repeat):
        t = time.perf_counter()
        total = 0
        for i in range(5_000_000):
            total += i
        best = min(best, time.perf_counter() - t)
    return best


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return (f"{cpu}, {os.cpu_count()} cores, {mem:.0f} GiB, {platform.system()} "
            f"{platform.release()}, Python {platform.python_version()}, rclpy (ros-jazzy "
            "wheels) with Fast DDS")


# --------------------------------------------------------------------------- 1. the limit


def ring(n_roles: int, executor: str, seconds: float = 3.0, fan: int = 1) -> tuple[float, float]:
    """Rounds per second of a closed ring of ``n_roles`` processes passing bursts of ``fan``
    messages, and the CPU seconds one process spends per delivery (take, callback,
    publish; :mod:`bench.ring`). The processes run under the launcher's default
    scheduling policy, as a run's nodes do."""
    env = _env(ZO_EXECUTOR=executor)
    cmd = [sys.executable, "-m", "bench.ring"]
    setup = children.setup(children.DEFAULT_POLICY)
    others = [subprocess.Popen([*cmd, str(r), str(n_roles), "1000", str(fan)], env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               preexec_fn=setup)
              for r in range(1, n_roles)]
    try:
        out = subprocess.run([*cmd, "0", str(n_roles), str(seconds), str(fan)], env=env,
                             capture_output=True, text=True, timeout=120,
                             preexec_fn=setup).stdout
    finally:
        for p in others:
            p.send_signal(2)
        for p in others:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
    m = re.search(r"RING rounds=(\d+) seconds=([\d.]+) cpu_s=([\d.]+)", out)
    if not m:
        raise RuntimeError(f"ring benchmark printed no result: {out!r}")
    rounds = int(m.group(1))
    return rounds / float(m.group(2)), float(m.group(3)) / max(rounds * fan, 1)


def deliveries_per_iteration(n: int, edges: int, clock: bool = False) -> int:
    """Subscriber callbacks per lockstep iteration: each pose to the field, its agent and
    its neighbours (2n + 2|E|); each reading to its agent, its neighbours and the recorder
    (2n + 2|E|); range reading, command and telemetry once (3n); ground truth twice; with
    ``clock``, /clock to the field and the n agents too (before they took time from stamps)."""
    return 7 * n + 4 * edges + 2 + (n + 1 if clock else 0)


def skeleton(executor: str, iterations: int = GRAPH_ITERATIONS, clock_subscribers: bool = False,
             scheduling: str = children.DEFAULT_POLICY, essential: bool = False,
             per_process: dict[str, dict[str, float]] | None = None) -> tuple[float, float]:
    """Iterations per second of the lockstep's graph with callbacks that only count
    (:mod:`bench.skeleton`), and its CPU milliseconds per iteration over all nine
    processes; ``clock_subscribers``: the graph as it was, with the field and the agents
    subscribed to /clock; ``scheduling``: the processes' policy, as ``zo-launch
    --scheduling`` sets it; ``essential``: the callbacks do the product's essential work
    (recording, f_k, the step) as well. ``per_process``, if given, is filled with each
    process's :func:`_threads` figures per iteration, as :func:`launch` gives them for the
    real run, over the middle of the run (:func:`_sampled_per_iteration`)."""
    hub, others = _start_skeleton(executor, iterations, clock_subscribers, scheduling,
                                  essential)
    outs: list[str] = []
    roles = _skeleton_roles()
    pids = {"hub": hub.pid, **{r: p.pid for r, p in zip(roles, others, strict=True)}}
    sampled: list[tuple[float, dict[str, tuple[float, float, int, int]]]] = []
    try:
        if per_process is not None:  # a sample every 0.5 s while the hub runs
            while hub.poll() is None:
                sample = {r: _threads(p) for r, p in pids.items()}
                # Kept only if the hub still ran after it: a hub ending meanwhile may have
                # been sampled as a zombie, its threads gone (its wake-ups came out
                # negative in a bench of 2026-12-24).
                if hub.poll() is None:
                    sampled.append((time.monotonic(), sample))
                time.sleep(0.5)
        out, err = hub.communicate(timeout=300)
        t_end = time.monotonic()
    finally:
        outs = _end_skeleton(hub, others)
    k, seconds, cpu = _skeleton_result(hub.returncode, out, err, outs)
    if per_process is not None:
        # The iterations ran in the last ``seconds`` before the hub ended.
        per_process.update(_sampled_per_iteration(sampled, t_end - seconds, seconds, k))
    return k / seconds, cpu / k * 1e3


def _skeleton_roles() -> tuple[str, ...]:
    """The graph's processes besides its hub."""
    return ("field", *(f"agent_{i}" for i in range(scenario.parse(DEFAULT_DOC).n)))


def _start_skeleton(executor: str, iterations: int, clock_subscribers: bool = False,
                    scheduling: str = children.DEFAULT_POLICY, essential: bool = False,
                    domain: int = DOMAIN, times: Path | None = None, go: Path | None = None,
                    ) -> tuple[subprocess.Popen[str], list[subprocess.Popen[str]]]:
    """Start :mod:`bench.skeleton`'s processes on ``domain``: (hub, the others); with
    ``times``, the hub writes each iteration's start there; with ``go``, it starts once
    that file exists."""
    env = _env(ZO_EXECUTOR=executor)
    env["ROS_DOMAIN_ID"] = str(domain)
    cmd = [sys.executable, "-m", "bench.skeleton",
           *(["--clock-subscribers"] if clock_subscribers else []),
           *(["--essential"] if essential else [])]
    setup = children.setup(scheduling)
    others = [subprocess.Popen([*cmd, role, str(iterations)], env=env, text=True,
                               stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                               preexec_fn=setup)
              for role in _skeleton_roles()]
    hub = subprocess.Popen([*cmd, "hub", str(iterations),
                            *(["--times", str(times)] if times else []),
                            *(["--go", str(go)] if go else [])],
                           env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           preexec_fn=setup)
    return hub, others


def _end_skeleton(hub: subprocess.Popen[str], others: list[subprocess.Popen[str]]) -> list[str]:
    """End the graph's processes (the hub killed if it still runs, the others asked to
    stop, SIGKILL after 10 s); the others' outputs."""
    if hub.poll() is None:
        hub.kill()
        hub.wait()
    for p in others:
        p.send_signal(signal.SIGINT)
    outs = []
    for p in others:
        try:
            outs.append(p.communicate(timeout=10)[0])
        except subprocess.TimeoutExpired:
            p.kill()
            outs.append(p.communicate()[0])
    return outs


def _skeleton_result(code: int | None, out: str, err: str,
                     outs: list[str]) -> tuple[int, float, float]:
    """(iterations, seconds, CPU seconds of all its processes) of a graph run, from what
    its hub and the others printed."""
    m = re.search(r"SKELETON iterations=(\d+) seconds=([\d.]+) cpu_s=([\d.]+)", out)
    if not m:
        raise RuntimeError(f"skeleton hub (exit {code}) printed no result: "
                           f"{out!r} {err[-1000:]!r}")
    k, seconds, cpu = int(m.group(1)), float(m.group(2)), float(m.group(3))
    for o in outs:
        mo = re.search(r"SKELETON iterations=(\d+) cpu_s=([\d.]+)", o)
        if not mo or int(mo.group(1)) < k:
            raise RuntimeError(f"a skeleton node answered too few iterations: {o!r}")
        cpu += float(mo.group(2))
    return k, seconds, cpu


def _launch_command(src: Path, runs_dir: str, iterations: int, *options: str) -> list[str]:
    """``zo-launch`` of the scenario file ``src`` for ``iterations`` as run ``b`` of
    ``runs_dir``, on the bench's domain and without the report, with ``options`` (defaults
    otherwise: the default lockstep)."""
    return [sys.executable, "-m", "zo_field.launch", str(src), "--runs-dir", runs_dir,
            "--name", "b", "--iterations", str(iterations), "--no-report",
            "--domain-id", str(DOMAIN), *options]


def _ended(proc: subprocess.Popen[Any]) -> bool:
    return proc.poll() is not None


def interleaved(iterations: int = INTERLEAVED_ITERATIONS, turn: float = interleave.TURN
                ) -> dict[str, list[interleave.Turn]]:
    """The default lockstep, its graph alone and its graph with the essential work
    (``"lockstep"``, ``"skeleton"``, ``"essential"``), ``iterations`` each, run at once
    and taking turns (:mod:`bench.interleave`); each one's turns in the span in which all
    three were stepping. Raises :class:`RunFailed` if the lockstep failed or held an agent,
    and RuntimeError if a graph did not finish."""
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "scenario.yaml"
        src.write_text(yaml.safe_dump(DEFAULT_DOC))
        with (Path(tmp) / "launch.out").open("w") as log:
            lock = subprocess.Popen(_launch_command(src, tmp, iterations), env=_env(),
                                    stdout=log, stderr=subprocess.STDOUT)
        go = Path(tmp) / "go"
        graphs = {name: _start_skeleton("events", iterations, essential=name == "essential",
                                        domain=DOMAIN + 1 + j, times=Path(tmp) / f"{name}.times",
                                        go=go)
                  for j, name in enumerate(("skeleton", "essential"))}
        runners = [interleave.Runner("lockstep", [lock.pid], functools.partial(_ended, lock))]
        runners += [interleave.Runner(name, [hub.pid, *(p.pid for p in others)],
                                      functools.partial(_ended, hub))
                    for name, (hub, others) in graphs.items()]
        folder = Path(tmp) / "b"
        status = StatusReader(folder / STATUS_FILE)
        try:
            # All start at once, without turns (which would make the lockstep's start, the
            # longest, three times as long), and the graphs wait at iteration 0 for the
            # turns, which begin once the lockstep steps.
            deadline = time.monotonic() + 180.0
            while status.last("started") is None and lock.poll() is None \
                    and time.monotonic() < deadline:
                status.poll()
                time.sleep(0.05)
            for r in runners:
                r.stop()
            go.touch()
            interleave.take_turns(runners, turn)
            code = lock.wait(timeout=60)
            said = {name: hub.communicate(timeout=60) for name, (hub, _) in graphs.items()}
        finally:  # each process ended once, whatever happened
            if lock.poll() is None:
                lock.kill()
                lock.wait()
            outs = {name: _end_skeleton(hub, others) for name, (hub, others) in graphs.items()}
        for name, (hub, _) in graphs.items():
            _skeleton_result(hub.returncode, *said[name], outs[name])
        status.poll()
        done = status.last("done")
        if code != 0 or done is None or done["held"]:
            last = (Path(tmp) / "launch.out").read_text(errors="replace")[-2000:]
            raise RunFailed(f"interleaved lockstep: exit {code}, end {done}: {last}", 0)
        with (folder / "bag" / "bag.mcap").open("rb") as f:
            clock = [m.log_time / 1e9 for _, _, m in make_reader(f).iter_messages(
                topics=[topics.CLOCK])]
        starts = {"lockstep": clock, **{name: [float(t) for t in (Path(tmp) / f"{name}.times")
                                               .read_text().split()] for name in graphs}}
        return interleave.turn_rates(starts, {r.name: r.turns for r in runners})


# --------------------------------------------------------------------- 2.–4. the system


def _process_cpu(pid: int) -> float | None:
    """CPU seconds (user + system, all threads) of a process so far, from /proc."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()
    except OSError:
        return None
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def launch(doc: dict[str, Any], iterations: int, *, executor: str = "events",
           per_process: int = 1, profile: Path | None = None,
           sample_rss: bool = False, fork: bool = False, discovery: str = "localhost",
           quality: bool = False, startup_timeout: float = 180.0,
           scheduling: str = children.DEFAULT_POLICY, transport: str = "auto",
           extra_env: dict[str, str] | None = None,
           start_attempts: int | None = None, run_timeout: float | None = None,
           threads: dict[str, dict[str, float]] | None = None) -> dict[str, Any]:
    """One distributed run; returns its figures. Everything is measured from outside: the
    status channel (start, iterations, seconds; ``ips`` is iterations over
    ``stepped_seconds``, iteration 0 to the last step), /proc (the hub's and every node's CPU from
    iteration 0 to the end, RSS), the bag; with ``profile`` every node runs under
    :mod:`bench.profiled`'s wrapper from the start of iteration 0 and leaves
    ``<pid>.prof`` there; with ``quality`` the run's tracking figures from its bag
    (``zo_field.sim.metrics``, as summary.json has them); ``start_attempts``: zo-launch's
    ``--start-attempts`` (None: its default); ``run_timeout``: seconds after which the
    launcher is interrupted (SIGINT, as Ctrl-C; SIGKILL 60 s later) and the run counts as
    failed (None: no limit). ``threads``, if given, is filled with each
    process's :func:`_threads` figures per iteration over the middle of the run (sampled
    every 0.5 s, :func:`_sampled_per_iteration`), as :func:`skeleton` takes them for its
    graph."""
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "scenario.yaml"
        src.write_text(yaml.safe_dump(doc))
        env = _env(**(extra_env or {}))
        if profile:
            env["ZO_BENCH_PROFILE"] = str(profile)
            env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "bench" / "profiled"),
                                                 env["PYTHONPATH"]])
        t0 = time.monotonic()
        proc = subprocess.Popen(
            _launch_command(src, tmp, iterations, "--executor", executor,
                            "--agents-per-process", str(per_process), "--discovery", discovery,
                            "--startup-timeout", str(startup_timeout), "--scheduling", scheduling,
                            "--transport", transport, *(["--fork-server"] if fork else []),
                            *([] if start_attempts is None
                              else ["--start-attempts", str(start_attempts)])),
            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        folder = Path(tmp) / "b"
        status = StatusReader(folder / STATUS_FILE)
        started = None
        rss: dict[str, float] = {}
        hub_cpu: list[float] = []
        pids: dict[str, int] = {}
        cpu_start: dict[int, float] = {}
        run_cpu = math.nan
        sampled: list[tuple[float, dict[str, tuple[float, float, int, int]]]] = []
        interrupted: float | None = None
        while proc.poll() is None:
            status.poll()
            if run_timeout is not None and time.monotonic() - t0 > run_timeout:
                if interrupted is None:
                    interrupted = time.monotonic()
                    proc.send_signal(signal.SIGINT)
                elif time.monotonic() - interrupted > 60.0:
                    proc.kill()
            if started is None and status.last("started") is not None:
                started = time.monotonic() - t0
                pids = json.loads((folder / "pids.json").read_text())
                cpu_start = {pid: _process_cpu(pid) or 0.0 for pid in pids.values()}
                if profile:
                    for pid in pids.values():
                        os.kill(pid, PROFILE_SIGNAL)
            if cpu_start and math.isnan(run_cpu) and status.last("done") is not None:
                run_cpu = sum((_process_cpu(pid) or c) - c for pid, c in cpu_start.items())
            if started is not None and status.last("done") is None:
                cpu = _process_cpu(pids["hub"])
                if cpu is not None:
                    hub_cpu.append(cpu)
                if threads is not None and (not sampled
                                            or time.monotonic() - sampled[-1][0] >= 0.5):
                    sampled.append((time.monotonic(),
                                    {r: _threads(pid) for r, pid in pids.items()}))
            if sample_rss and started is not None and not rss and status.last("progress"):
                rss = _rss(folder)
            time.sleep(0.05)
        wall = time.monotonic() - t0
        out = proc.stdout.read().decode() if proc.stdout else ""
        if proc.returncode != 0 or interrupted is not None:
            ready = sum("ready: every endpoint matched" in f.read_text(errors="replace")
                        for f in (folder / "logs").glob("agent_*.log"))
            kept = _keep_failed(folder)
            print(f"bench: a run failed ({proc.returncode}); its logs and status: {kept}; "
                  f"the launcher's last words: {out[-600:]}", file=sys.stderr, flush=True)
            progress = status.last("progress")
            waiting = status.last("waiting")
            why = (f"stopped after {run_timeout:.0f} s" if interrupted is not None
                   else f"failed ({proc.returncode})")
            raise RunFailed(f"run {why}: {out[-2000:]}", ready, started,
                            None if progress is None else int(progress["k"]),
                            run_timeout if interrupted is not None else None,
                            _waited_for(waiting))
        status.poll()
        pids = pids or json.loads((folder / "pids.json").read_text())  # a run too short to see
        done = status.last("done")
        assert done is not None, "the hub reported no end of the run on its status channel"
        k, seconds = int(done["k"]), float(done["seconds"])
        # The lockstep's rate, as the skeleton's: from iteration 0 to the last step, without
        # the run's end (the wait for the last telemetry in flight, the bag's close).
        stepped = float(done["stepped_seconds"])
        if threads is not None and started is not None:
            # The iterations ran from the hub's "started" (seen within 0.05 s) for
            # ``stepped`` seconds.
            threads.update(_sampled_per_iteration(sampled, t0 + started, stepped, k))
        from zo_field.bag.tools import info

        facts = info(folder / "bag")
        sc = scenario.parse(doc)
        n = sc.n
        bag_bytes = (folder / "bag" / "bag.mcap").stat().st_size
        tracking: dict[str, Any] = {}
        if quality:
            from zo_field.bag.reader import read_run, to_result
            from zo_field.sim.metrics import metrics

            rec = read_run(folder / "bag", n, sc.dimension, sc.dt)
            tracking = metrics(to_result(rec, sc), sc)
            tracking["equals_simulator"] = bool(np.array_equal(
                rec.x, sim.simulate(sc, iterations=k).x))
        return {"compression": compression_ratio(folder / "bag" / "bag.mcap"),
                "iterations": k, "seconds": seconds, "ips": k / stepped, "held": done["held"],
                "hub_cpu_s": hub_cpu[-1] - hub_cpu[0] if len(hub_cpu) > 1 else math.nan,
                "startup_s": started, "wall_s": wall,
                # Node processes the launcher restarted in start-up (zo_field.launch.stall).
                "stall_restarts": out.count("; restarting it ("),
                # Starts of the whole system anew (zo-launch --start-attempts).
                "start_retries": out.count("starting every node anew"),
                "n": n, "messages": facts["messages"], "topics": facts["topics"],
                "bag_bytes_per_iteration": bag_bytes / max(k, 1), "rss_mib": rss,
                "processes": len(pids), "pids": pids, "run_cpu_s": run_cpu,
                "tracking": tracking}


def paired(a: list[float], b: list[float]) -> tuple[float, list[float]]:
    """The median of the ratios a_i / b_i of runs taken one after the other, and the
    ratios: this machine's speed changes between rounds by up to 2×, so a ratio of two
    medians can pair a fast round's run with a slow round's. A shorter list holds runs of
    the first rounds only (the kept event threads, normal scheduling)."""
    each = [x / y for x, y in zip(a, b, strict=False)]
    return statistics.median(each), each


def _listed(ratios: list[float]) -> str:
    return ", ".join(f"{r:.2f}" for r in ratios)


def _pp_row(name: str, *groups: list[dict[str, float] | None]) -> str:
    """A row of the per-process table: CPU, wake-ups and times scheduled per iteration of
    each group (mean over its processes; — where a figure is missing)."""
    cells = []
    for key, fmt in (("cpu_ms", ".2f"), ("wakeups", ".1f"), ("slices", ".1f")):
        for group in groups:
            vals = [g[key] for g in group if g]
            cells.append(format(statistics.mean(vals), fmt) if vals else "—")
    return f"| {name} | " + " | ".join(cells) + " |"


def inprocess_costs(iterations: int = 1000, rounds: int = 2) -> dict[str, dict[str, float]]:
    """``python -m bench.inprocess``'s figures: graph → role → µs per iteration, the least
    of ``rounds`` alternating rounds (a cost, so the round least disturbed by the rest of
    the machine is the truest)."""
    res = subprocess.run([sys.executable, "-m", "bench.inprocess", str(iterations),
                          str(rounds)], env=_env(), capture_output=True, text=True, timeout=900)
    out: dict[str, dict[str, float]] = {}
    for line in res.stdout.splitlines():
        m = re.match(r"INPROCESS graph=(\w+) (.*)", line)
        if m:
            got = {k: float(v) for k, v in (kv.split("=") for kv in m.group(2).split())}
            old = out.setdefault(m.group(1), got)
            out[m.group(1)] = {k: min(v, old[k]) for k, v in got.items()}
    if set(out) != {"product", "skeleton", "essential"}:
        raise RuntimeError(f"bench.inprocess failed (exit {res.returncode}): "
                           f"{res.stderr[-1000:]}")
    return out


def compression_ratio(mcap_path: Path) -> float:
    """Uncompressed over compressed bytes of a bag's chunks (from its summary)."""

    with mcap_path.open("rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None or not summary.chunk_indexes:
        return 1.0
    return (sum(c.uncompressed_size for c in summary.chunk_indexes)
            / max(1, sum(c.compressed_size for c in summary.chunk_indexes)))


def _rss(folder: Path) -> dict[str, float]:
    out = {}
    for name, pid in json.loads((folder / "pids.json").read_text()).items():
        try:
            for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    out[name] = int(line.split()[1]) / 1024
        except OSError:
            pass
    return out


def expected_messages(sc: scenario.Scenario, k: int) -> int:
    """Messages the protocol publishes in a run of k iterations (what the bag must hold),
    not counting /diagnostics."""
    n = sc.n
    per_iteration = 1 + 1 + n * 5 + 2  # clock, markers, (pose, proximity, measurement,
    #                                    cmd_vel, telemetry) per agent, ground truth (2)
    final = 1 + 1 + n * 2 + 2  # clock, markers, pose and measurement, ground truth
    return per_iteration * k + final


PROFILE_CATEGORIES = (
    ("rclpy executor in C++: wait, take, deserialise (inside its spin)", "spin_"),
    ("DDS write (publish)", "publish"),
    ("CDR serialisation (rclpy, markers)", "rclpy_serialize"),
    ("CDR deserialisation (rclpy, diagnostics)", "rclpy_deserialize"),
)
MESSAGES = "message encoding and decoding (Python: rosbags, convert, rclpy message classes)"


#: The product's own code, as profile file names show it.
PRODUCT = ("zo_agent/", "zo_field/", "zo_msgs_py/")


def product_functions(folder: Path, pid: int, top: int = 6) -> list[tuple[str, float, float]]:
    """The product's functions that took the most CPU in one profiled process: (module:
    function, own seconds, seconds including callees), by seconds including callees, with
    the spin loop and the process's entry points left out (they include everything)."""
    path = folder / f"{pid}.prof"
    if not path.exists():
        return []
    st = pstats.Stats(str(path))
    rows = []
    for (file, _line, func), (_cc, _nc, tt, ct, _callers) in st.stats.items():  # type: ignore[attr-defined]
        where = next((file[file.index(m):] for m in PRODUCT if m in file), None)
        if where is None or func in ("spin", "run", "main", "<module>"):
            continue
        rows.append((f"{where.removesuffix('.py')}:{func}", tt, ct))
    return sorted(rows, key=lambda r: -r[2])[:top]


def profile_split(folder: Path, pids: list[int] | None = None) -> dict[str, float]:
    """CPU seconds by category over every profiled process (cProfile on process time), or
    over those of ``pids``."""
    cats = {name: 0.0 for name, _ in PROFILE_CATEGORIES}
    cats |= {MESSAGES: 0.0, "math (core, fields)": 0.0,
             "recording (mcap writer)": 0.0, "node callbacks (Python)": 0.0,
             "rclpy Python layer": 0.0, "other": 0.0}
    files = (folder.glob("*.prof") if pids is None
             else [folder / f"{pid}.prof" for pid in pids if (folder / f"{pid}.prof").exists()])
    for f in files:
        st = pstats.Stats(str(f))
        for (file, _line, func), (_cc, _nc, tt, _ct, _callers) in st.stats.items():  # type: ignore[attr-defined]
            if file == "~":
                for name, key in PROFILE_CATEGORIES:
                    if key in func:
                        cats[name] += tt
                        break
                else:
                    if "numpy" in func or "linalg" in func:
                        cats["math (core, fields)"] += tt
                    elif "_struct" in func or "pack" in func or "memoryview" in func:
                        cats[MESSAGES] += tt
                    else:
                        cats["other"] += tt
            elif any(m in file for m in ("/msg/_", "zo_msgs_py/convert", "rosbags/")):
                cats[MESSAGES] += tt
            elif any(m in file for m in ("zo_agent/core/", "zo_field/world/", "zo_field/sim/",
                                         "numpy/")):
                cats["math (core, fields)"] += tt
            elif "mcap/" in file or "recorder.py" in file:
                cats["recording (mcap writer)"] += tt
            elif any(m in file for m in ("zo_agent/ros/", "zo_field/ros/",
                                         "zo_msgs_py/runtime")):
                cats["node callbacks (Python)"] += tt
            elif "rclpy/" in file:
                cats["rclpy Python layer"] += tt
            else:
                cats["other"] += tt
    return cats


def _threads(pid: int) -> tuple[float, float, int, int]:
    """(CPU s of all threads, CPU s of Fast DDS's own threads, voluntary context switches,
    times scheduled in) of a process, from /proc. Fast DDS names its threads ``dds.*``;
    the last figure counts every time a thread got a core (``schedstat``), so it counts
    the preemptions of a running thread as well as the wake-ups."""
    total = dds = 0.0
    switches = slices = 0
    tick = os.sysconf("SC_CLK_TCK")
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            stat = (task / "stat").read_text()
            status = (task / "status").read_text()
            name = (task / "comm").read_text().strip()
        except OSError:
            continue  # the thread ended meanwhile
        f = stat.split(")")[-1].split()
        cpu = (int(f[11]) + int(f[12])) / tick
        total += cpu
        if name.startswith("dds."):
            dds += cpu
        m = re.search(r"^voluntary_ctxt_switches:\s+(\d+)", status, re.M)
        switches += int(m.group(1)) if m else 0
        with contextlib.suppress(OSError, IndexError, ValueError):
            slices += int((task / "schedstat").read_text().split()[2])
    return total, dds, switches, slices


def _per_iteration(c0: dict[str, tuple[float, float, int, int]],
                   c1: dict[str, tuple[float, float, int, int]],
                   it: float) -> dict[str, dict[str, float]]:
    """Per process, the :func:`_threads` figures between two samples over ``it``
    iterations."""
    return {n: {"cpu_ms": (c1[n][0] - c0[n][0]) / it * 1e3,
                "dds_ms": (c1[n][1] - c0[n][1]) / it * 1e3,
                "wakeups": (c1[n][2] - c0[n][2]) / it,
                "slices": (c1[n][3] - c0[n][3]) / it} for n in c1 if n in c0}


def _sampled_per_iteration(sampled: list[tuple[float, dict[str, tuple[float, float, int, int]]]],
                           first: float, seconds: float,
                           k: int) -> dict[str, dict[str, float]]:
    """Per process, the :func:`_threads` figures per iteration of a run whose ``k``
    iterations ran for ``seconds`` from monotonic time ``first``, from ``sampled``
    (time, figures) pairs: between the first and the last sample over the run's middle,
    a margin of 1 s (a fifth of a run shorter than 5 s) left off at each end, so that
    neither the start-up nor the end counts; the iterations between them in proportion
    to the time."""
    margin = min(1.0, seconds / 5)
    window = [x for x in sampled if first + margin <= x[0] <= first + seconds - margin]
    if len(window) < 2:
        raise RuntimeError(f"a run of {seconds:.1f} s has {len(window)} samples of its "
                           "threads over its middle, too few to measure it")
    (ta, a), (tb, b) = window[0], window[-1]
    return _per_iteration(a, b, (tb - ta) * k / seconds)


# --------------------------------------------------------------------- 5. the simulator


#: Runs of each simulator row, the best kept: a run of the batch engine at n = 61 takes a
#: quarter of a second, and in a bench of 2026-12-24 all three of a row fell in one slow
#: spell of the host (38,035 agent-iterations/s at n = 61, against 72,286 in the bench an
#: hour before, the same code).
SIMULATOR_REPEATS = 5


def simulator_rate(rings: int, iterations: int, engine: str = "agent",
                   repeat: int = SIMULATOR_REPEATS) -> tuple[int, float]:
    """(n, agent-iterations per second) of the simulator with certificates on the scale
    table's lattice (:func:`scale_doc`), best of ``repeat`` runs (a shared machine's
    interference only ever slows a run down)."""
    sc = scenario.parse(scale_doc(rings, iterations))
    best = math.inf
    for _ in range(repeat):
        t = time.perf_counter()
        sim.simulate(sc, engine=engine)
        best = min(best, time.perf_counter() - t)
    return sc.n, sc.n * iterations / best


# --------------------------------------------------------------------- 7. replay


#: Iterations of the run that section 7 replays (15 s of simulated time at dt = 0.1: its
#: 1× replay takes that long).
REPLAY_ITERATIONS = 150


def replay_loss(bag_doc: dict[str, Any], rates: list[float]) -> list[tuple[float, int, int]]:
    """(rate, sent, received) for replays of a recorded default run into one subscriber
    of every topic with the recorded QoS."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from zo_field.bag.replay import message_class, recorded_qos

    out = []
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "s.yaml"
        src.write_text(yaml.safe_dump(bag_doc))
        subprocess.run(_launch_command(src, tmp, REPLAY_ITERATIONS), env=_env(), check=True,
                       capture_output=True)
        bag = Path(tmp) / "b" / "bag"
        from zo_field.bag.tools import info

        topics_ = info(bag)["topics"]
        qos = recorded_qos(bag)
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=DOMAIN)
        node = Node("replay_counter", context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        count = [0]
        for name, t in topics_.items():
            if name == "/clock":
                continue
            node.create_subscription(message_class(t["type"]), name,
                                     lambda _m: count.__setitem__(0, count[0] + 1),
                                     qos.get(name, 16), raw=True)
        stop = threading.Event()

        def spin() -> None:
            while not stop.is_set():
                ex.spin_once(timeout_sec=0.05)

        th = threading.Thread(target=spin, daemon=True)
        th.start()
        try:
            for rate in rates:
                count[0] = 0
                res = subprocess.run([sys.executable, "-m", "zo_field.bag.replay", str(bag),
                                      "--rate", str(rate), "--json"], env=_env(),
                                     capture_output=True, text=True, timeout=300)
                sent = json.loads(res.stdout[res.stdout.index("{"):])["messages"]
                end = time.monotonic() + 2.0
                while count[0] < sent and time.monotonic() < end:
                    time.sleep(0.05)
                out.append((rate, sent, count[0]))
        finally:
            stop.set()
            th.join(timeout=5)
            node.destroy_node()
            rclpy.try_shutdown(context=ctx)
    return out


# --------------------------------------------------------------------- main


# --------------------------------------------------------------------- 3. scale


#: Sizes of the scale table: (lattice rings, agents).
SCALE_SIZES = ((1, 7), (2, 19), (3, 37), (4, 61), (6, 127))
#: Iterations of each scale run: long enough to form and track from a start near the
#: source (the last third is the steady state the quality columns describe).
SCALE_ITERATIONS = 200
#: Start-up deadline of a scale run: the largest that start are ready in 10-30 s (forked,
#: with a discovery server); 127 agents as 129 processes needed 98-106 s on a slowed
#: host (probe 0.4 s, 2026-12-21), so the row says whether this host makes it in time.
SCALE_STARTUP = 60.0
#: Start-up deadline of the 61-agent start-up table's rows through a discovery server:
#: SCALE_STARTUP, the forked starts' (9-62 s in the benches of 2026-12-15 to 22, the
#: longest those that needed a stalled node restarted). Each start is tried once: a second
#: start (zo-launch's fault recovery, not its start-up) would only lengthen the bench.
STARTUP_TABLE_DEADLINE = SCALE_STARTUP
#: Start-up deadline of the table's rows with simple discovery: cold interpreters took
#: 51-129 s or did not start in 60 s, forked ones 62-63 s or did not start in 60 s, in
#: the benches of 2026-12-15 to 22. The row is there to say whether such a start meets
#: the goal (20 s); 1.5 times the goal says that, and waiting 60 s twice for starts known
#: to be slow cost the bench a minute.
SIMPLE_DISCOVERY_DEADLINE = 30.0
#: Iterations of each start of the start-up table: enough for its rate. It was 40; over
#: shared memory with a server (the table's last row) the run went at 0.6 it/s in the
#: bench of 2026-12-22, as stalls held agents, and its 40 iterations took a minute.
STARTUP_TABLE_ITERATIONS = 20
#: Seconds each start of the start-up table may take, start included: its shared-memory
#: row (Fast DDS 2.14's stalls, eProsima/Fast-DDS#6485) once ran its 20 iterations at
#: 0.03 it/s, every one waiting out the hub's hold of an agent (2026-12-24), for over five
#: minutes.
STARTUP_TABLE_LIMIT = 120.0
#: Processes beyond which a start is tried once and a run has :data:`LARGE_RUN_LIMIT`
#: seconds in all: 127 agents as 129 processes started, on a slowed host, in 106 s, and
#: then a node stood still and every iteration waited out the hub's hold (5-10 s each):
#: 200 of them would take the bench 20 minutes longer.
PARTICIPANT_LIMIT = 100
#: Seconds a run of more than PARTICIPANT_LIMIT processes may take, start included.
LARGE_RUN_LIMIT = 240.0
#: Start-up deadline of a scale run of more than PARTICIPANT_LIMIT processes. 127 agents as
#: 129 processes, on this host at its good speed (probe 0.18 s, 2026-12-22): all nodes ready
#: after about 80 s in 2 of 3 starts, then 40 iterations at 5.3 it/s; the third did not
#: start in 240 s. Until discovery settles, DDS alone keeps both cores busy: forked
#: participants with one idle node each (`python -m bench.participants 30 60 100`, through
#: a discovery server, over UDP) spent 5.6, 20.2 and 71.1 s of CPU in all until they were
#: idle, 5, 12 and 46 s after the first fork, nearly all in Fast DDS's threads: growing
#: with the square of the participants, most likely as each matches every other on
#: ros_discovery_info, the one topic they all share. SCALE_STARTUP would only ever say
#: "did not start".
LARGE_STARTUP = 150.0


def _keep_failed(folder: Path) -> Path:
    """Copy a failed run's logs and status channel out of its temporary folder, which
    goes with the run, so that the failure can be read afterwards; returns the copy."""
    kept = Path(tempfile.mkdtemp(prefix="zo_bench_failed_"))
    if (folder / "logs").is_dir():
        shutil.copytree(folder / "logs", kept / "logs")
    for name in (STATUS_FILE, "pids.json"):
        if (folder / name).exists():
            shutil.copy2(folder / name, kept / name)
    return kept


class RunFailed(RuntimeError):
    """A benchmark run that did not finish; ``ready``: agent processes whose node had
    matched every endpoint (from their logs); ``started``: seconds to the hub's "all nodes
    ready", None if it never came; ``k``: the last iteration the hub reported, if any;
    ``limit``: the seconds it was given in all, if it was stopped for them; ``waited``:
    nodes the hub still waited for when it last said whom (not ready yet, or not heard
    lately): an agent can match every endpoint of its own while the field has not matched
    its subscriptions, or while the hub does not hear it."""

    def __init__(self, message: str, ready: int, started: float | None = None,
                 k: int | None = None, limit: float | None = None, waited: int = 0) -> None:
        super().__init__(message)
        self.ready, self.started, self.k, self.limit = ready, started, k, limit
        self.waited = waited


def _waited_for(waiting: dict[str, Any] | None) -> int:
    """Nodes the hub's "waiting" status ``waiting`` still waits for: not ready or silent."""
    if waiting is None:
        return 0
    return len(set(waiting.get("unready", [])) | set(waiting.get("silent", [])))


def _not_started(exc: RunFailed, n: int, deadline: float) -> str:
    """What a row whose start missed its ``deadline`` says."""
    text = (f"did not start: {exc.ready} of {n} agents matched every endpoint within "
            f"{deadline:.0f} s")
    if exc.waited:
        text += f"; the hub still waited for {exc.waited} nodes (not ready or not heard)"
    return text


def _failed_row(exc: RunFailed, n: int, k: int, deadline: float = SCALE_STARTUP) -> str:
    """What a scale row that did not finish says instead of its figures (``deadline``: the
    start-up deadline it had)."""
    if exc.started is None:
        return _not_started(exc, n, deadline)
    within = "" if exc.limit is None else f" within {exc.limit:.0f} s in all"
    return f"started in {exc.started:.1f} s, then reached iteration {exc.k or 0} of {k}{within}"


def scale_doc(rings: int, iterations: int = SCALE_ITERATIONS) -> dict[str, Any]:
    """The shipped lattice scenario with ``rings`` rings, started in a box around the
    source's start, so that it is formed and tracking within the run."""
    doc: dict[str, Any] = yaml.safe_load(scenario.builtin("lattice").read_text())
    doc["formation"]["rings"] = rings
    n = 1 + 3 * rings * (rings + 1)
    half = 2.0 * n ** 0.5 + 4.0
    doc["initial"] = {"kind": "random_box", "low": [10.0 - half, -half],
                      "high": [10.0 + half, half], "min_separation": 2.0, "assign": "nearest"}
    doc["iterations"] = iterations
    return doc


def _scale_row(label: str, r: dict[str, Any], k: int) -> str:
    mem = statistics.median(r["rss_mib"].values()) if r["rss_mib"] else math.nan
    q = r["tracking"]
    cpu = r["run_cpu_s"] / (r["n"] * k) * 1e6
    return (f"| {r['n']} | {label} | {r['processes']} | {r['ips']:.1f} | {cpu:.0f} | "
            f"{r['startup_s']:.1f} | {mem:.0f} | {r['bag_bytes_per_iteration']:.0f} | "
            f"{q['in_shape_at']} | {q['error_to_shape']:.2f} | "
            f"{q['mean_centroid_distance']:.2f} | {q['min_pairwise_distance']:.2f} | "
            f"{_equality(q['equals_simulator'], r['held'])} |")


def _equality(equal: bool, held: int) -> str:
    """The "= simulator" cell: a run in which the hub held agents for want of their
    commands (``command_timeout``) differs from the simulator, and says why."""
    if equal:
        return "yes"
    return f"**no**: {held} agent-iterations held" if held else "**no**"


def scale_section(quick: bool, log: Callable[[str], None] = print) -> list[str]:
    """Section 3: the scale table (one process per agent and grouped) and 61 agents as 63
    processes started four ways."""
    k = 120 if quick else SCALE_ITERATIONS
    lines = ["## 3. Scale", "",
             f"The shipped `lattice` scenario (hexagonal lattices, additive barrier, λ by the "
             f"potential rule), {k} iterations from a random start in a box around the "
             "source's start, so that every run forms and tracks. Each size twice: one process "
             "per agent, and the agents grouped four processes' worth (`--agents-per-process "
             "⌈n/4⌉`), both with `--fork-server --discovery server`. CPU = every node "
             "process's CPU from iteration 0 to the end, per agent-iteration; start-up = the "
             "launcher's start to iteration 0 (the hub's \"all nodes ready\", and from "
             f"{settle.SETTLE_PROCESSES} node processes the wait for DDS discovery to settle "
             "after it, `zo-launch --settle`), ready within "
             f"{SCALE_STARTUP:.0f} s ({LARGE_STARTUP:.0f} s beyond {PARTICIPANT_LIMIT} "
             "processes, one start); RSS = median over the "
             "processes during the run. Tracking quality of the same runs, from their bags: "
             "the iteration from which the group holds its shape (up to position and scale), "
             "the steady mean f − f* over the shape's own (the desired shape centred on the "
             "minimiser), the steady mean distance of the centroid from the minimiser, the "
             "closest pair over the run, and whether the run equals the reference simulator "
             "bit for bit.", "",
             "| n | agents per process | processes | it/s | CPU µs / agent-iteration | "
             "start-up + discovery s | median RSS / process MiB | bag bytes / iteration | "
             "in shape from | error / shape's | ‖centroid − x*‖ | closest pair | = simulator |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    #: The 61-agent run of one process per agent, which is also the start-up table's
    #: "forked, server, batch" row (the same launch, so it is not run twice).
    sixty_one: dict[str, Any] | None = None
    for rings, n in SCALE_SIZES[:2] if quick else SCALE_SIZES:
        doc = scale_doc(rings, k)
        group = math.ceil(n / 4)
        for per in (1, group):
            processes = math.ceil(n / per) + 2
            large = processes > PARTICIPANT_LIMIT
            deadline = LARGE_STARTUP if large else SCALE_STARTUP
            log(f"scale: {n} agents, {per} per process")
            try:
                r = launch(doc, k, per_process=per, sample_rss=True, fork=True,
                           discovery="server", quality=True, startup_timeout=deadline,
                           start_attempts=1 if large else None,
                           run_timeout=LARGE_RUN_LIMIT if large else None)
            except RunFailed as exc:  # said in the table, not hidden
                lines.append(f"| {n} | {per} | {processes} | {_failed_row(exc, n, k, deadline)} "
                             "| | | | | | | | | |")
                continue
            lines.append(_scale_row("1" if per == 1 else str(per), r, k))
            if n == 61 and per == 1:
                sixty_one = r
    form = scenario.parse(scale_doc(1)).formation
    lines += ["", "Deliveries per iteration (subscriber callbacks) are 7n + 4|E| + 2 "
              f"({deliveries_per_iteration(form.n, len(form.edges()))} for n = 7): each pose "
              "goes to the field, its agent and its neighbours; each reading to its agent, its "
              "neighbours and the recorder; range reading, command and telemetry once; ground "
              "truth twice (no node but tools subscribes /clock). They grow linearly in n "
              "(|E| ≤ 3n on a lattice).", ""]
    lines += ["### 61 agents as 63 processes, started four ways", "",
              "`zo-launch` of the 61-agent lattice above with `--agents-per-process 1`: each "
              "node a cold interpreter or forked from one that has imported them "
              "(`--fork-server`), discovery between every pair of participants (simple "
              "discovery, `--discovery localhost`) or through one Fast DDS discovery server "
              "(`--discovery server`), and topic data as `--transport auto` (the default) "
              "chooses, over UDP on 127.0.0.1 from 16 node processes with a server and over "
              "Fast DDS's shared memory otherwise, or, in the last row, over shared memory "
              f"with a server (`--transport shm`). {STARTUP_TABLE_ITERATIONS} "
              "iterations each and one start each (`--start-attempts 1`) with a deadline of "
              f"{SIMPLE_DISCOVERY_DEADLINE:.0f} s with simple discovery (its starts took "
              "51-129 s or more in the benches of 2026-12-15 to 22) and "
              f"{STARTUP_TABLE_DEADLINE:.0f} s with a server, but the third row is the scale "
              "table's run above (forked, "
              f"with a server, {k} iterations, {SCALE_STARTUP:.0f} s per start), "
              "the same launch, not run twice:", "",
              "| nodes started as | discovery | topic data | start-up + discovery s | it/s | "
              "median RSS / process MiB | CPU µs / agent-iteration | stalled nodes restarted "
              "| agent-iterations held |",
              "|---|---|---|---|---|---|---|---|---|"]
    if quick:
        return [*lines, "(not in --quick)", ""]
    doc = scale_doc(4, STARTUP_TABLE_ITERATIONS)
    for fork, how, transport in ((False, "localhost", "auto"), (True, "localhost", "auto"),
                                 (True, "server", "auto"), (True, "server", "shm")):
        started = "forked" if fork else "cold interpreters"
        over = {"udp": "UDP", "shm": "shared memory"}[
            transport_for(transport, scenario.parse(doc), 1, how)]
        deadline = SIMPLE_DISCOVERY_DEADLINE if how == "localhost" else STARTUP_TABLE_DEADLINE
        log(f"start-up: {started}, {how}, {over}")
        try:
            if (fork, how, transport) == (True, "server", "auto") and sixty_one is not None:
                r = sixty_one  # the scale table's run: the same launch
            else:
                r = launch(doc, STARTUP_TABLE_ITERATIONS, per_process=1, sample_rss=True,
                           fork=fork, discovery=how, transport=transport,
                           startup_timeout=deadline, start_attempts=1,
                           run_timeout=STARTUP_TABLE_LIMIT)
        except RunFailed as exc:  # said in the table, not hidden
            row = _failed_row(exc, 61, STARTUP_TABLE_ITERATIONS, deadline)
            lines.append(f"| {started} | {how} | {over} | {row} (one start) | | | | | |")
            continue
        mem = statistics.median(r["rss_mib"].values()) if r["rss_mib"] else math.nan
        lines.append(f"| {started} | {how} | {over} | "
                     f"{r['startup_s']:.1f} | {r['ips']:.1f} | {mem:.0f} | "
                     f"{r['run_cpu_s'] / (r['n'] * r['iterations']) * 1e6:.0f} | "
                     f"{r['stall_restarts']} | "
                     f"{r['held']} |")
    lines += ["", "Simple discovery has every participant announce itself and every endpoint "
              "to every other, so its traffic grows with the square of the processes; with a "
              "server each node learns only the endpoints it matches. Forking saves each node "
              "its imports and an agent its compiled step (about a second of CPU). Stalled "
              "nodes restarted: node processes the launcher killed and started anew because "
              "the hub had not heard them for 10 s (a Fast DDS participant deadlocked in its "
              "shared-memory transport, zo_field.launch.stall); the start-up includes them, "
              "and a start of the whole system anew if one was needed (zo-launch "
              "--start-attempts). Agent-iterations held: iterations in which the hub held an "
              "agent in place for want of its command; an agent ready but deaf from the start "
              "(its shared-memory port re-created under it, another face of the same "
              "transport's fault) is replaced in iteration 0 by one that catches up "
              "(--catch-up, on from 16 node processes), so none is held. Over UDP neither "
              "fault exists (docs/ros_graph.md, \"Topic data over UDP for large runs\").", ""]
    return lines


# --------------------------------------------------------------------- 5. one agent's step


def agent_step_cost(repeat: int = 5, number: int = 300) -> list[tuple[int, int, float, float]]:
    """(d, neighbours, µs of agent_step, µs of the numpy reference): a formed neighbourhood
    near no source, 12 sensed agents, with certification; best of ``repeat`` × ``number``."""
    import timeit

    from zo_agent import AgentParams, agent_step
    from zo_agent.core.step import reference_step

    rng = np.random.default_rng(1)
    params = AgentParams(lipschitz=4.0, lipschitz_phi=12.0)
    out = []
    for d in (2, 3):
        for m in (3, 6):
            angle = np.linspace(0.0, 2.0 * np.pi, m, endpoint=False) + rng.normal(0.0, 0.05, m)
            x_i = np.full(d, 0.1)
            x_nb = np.zeros((m, d))
            x_nb[:, 0], x_nb[:, 1] = 4.0 * np.cos(angle), 4.0 * np.sin(angle)
            if d == 3:
                x_nb[:, 2] = rng.normal(0.0, 1.5, m)
            y_nb = np.sum((x_nb - 30.0) ** 2, axis=1)
            y_i = float(np.sum((x_i - 30.0) ** 2))
            c_nb = -x_nb + rng.normal(0.0, 0.1, (m, d))
            rel = rng.normal(0.0, 1.0, (12, d))
            rel *= rng.uniform(1.5, 4.0, (12, 1)) / np.linalg.norm(rel, axis=1)[:, None]
            args = (x_i, y_i, x_nb, y_nb, c_nb, rel, params)
            times = [min(timeit.repeat(functools.partial(f, *args), number=number,
                                       repeat=repeat)) / number * 1e6
                     for f in (agent_step, reference_step)]
            out.append((d, m, times[0], times[1]))
    return out


def step_compile_cost() -> tuple[float, float, float]:
    """Seconds of a new process: importing numba, compiling the float path with an empty
    cache, and loading it from that cache (``NUMBA_CACHE_DIR``, a fresh folder)."""
    code = ("import time; t = time.perf_counter(); import numba; t1 = time.perf_counter(); "
            "from zo_agent.core import scalar; t2 = time.perf_counter(); scalar.warm_up(); "
            "print(t1 - t, time.perf_counter() - t2)")
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        runs = [[float(x) for x in subprocess.run(
            [sys.executable, "-c", code], env=env, check=True, capture_output=True,
            text=True).stdout.split()] for _ in range(2)]
    return runs[1][0], runs[0][1], runs[1][1]


def run(quick: bool) -> str:
    """Every measurement, as the text of docs/benchmarks.md. One long function on
    purpose: its sections share their measurements (the lockstep runs feed the CPU,
    recording and tracking sections), and each section is marked and reads on its own."""
    lines = ["# Benchmarks", "", f"Machine: {machine()}.", "",
             f"Produced by `python -m bench{' --quick' if quick else ''}` on "
             f"{time.strftime('%Y-%m-%d')}; every figure below comes from that run.", ""]
    t_bench = time.monotonic()
    probe_start = host_speed()
    started: list[tuple[str, float]] = []  # (section, when it began), for its duration

    def log(msg: str) -> None:
        print(f"[{time.monotonic() - t_bench:6.0f} s] {msg}", flush=True)

    def section(name: str) -> None:
        started.append((name, time.monotonic()))
        log(f"section: {name}")

    section("1–2. the ring, the lockstep rounds and their graphs")

    # 1 & 2: the limit and the lockstep, per executor. The ring rate drifts on a shared
    # machine, so a 3-ring is measured right before every lockstep run and the ratio is
    # median over median.
    lines += ["## 1–2. The middleware's limit and the lockstep rate", "",
              "Ring: a `PointStamped` token passed around a closed ring of processes with the "
              "system's QoS; a lockstep iteration needs at least three sequential hops (pose → "
              "measurement → command), so the 3-process ring rate is the ceiling. One-hop "
              "latency = half a 2-process ping-pong round. The 3-ring is measured right before "
              "each lockstep run (median and range below). CPU per delivery = one take, one "
              "Python callback and one publish in one process: alone (the process sleeps "
              "between deliveries, as in the ring) and with 12 arriving together (bursts of 12 "
              "messages on 12 topics, about an agent's inputs of one iteration).", "",
              "| executor | one-hop latency | 3-ring rounds/s: median (range) | CPU per "
              "delivery: alone / 12 together | lockstep it/s (median) | runs | ratio to ring |",
              "|---|---|---|---|---|---|---|"]
    # Three rounds: the ratio of goal 1 comes from the graphs taking turns (turns, below),
    # and with four and the turns the bench took 20.8 minutes (2026-12-24).
    runs_n, k_lock = (2, 300) if quick else (3, GRAPH_ITERATIONS)
    k_turns = 600 if quick else INTERLEAVED_ITERATIONS
    lock: dict[str, list[dict[str, Any]]] = {}
    ring_rate: dict[str, float] = {}
    costs: dict[str, tuple[float, float]] = {}
    bare: list[tuple[float, float]] = []  # the graph alone: (it/s, CPU ms per iteration)
    essential: list[tuple[float, float]] = []  # the graph with the essential work
    bare_pp: dict[str, dict[str, float]] = {}  # per process, from the first run of each
    essential_pp: dict[str, dict[str, float]] = {}
    before: list[tuple[float, float]] = []  # the graph with /clock subscribers, as it was
    # The graph and the run with the nodes under SCHED_OTHER, as they ran before batch.
    bare_normal: list[tuple[float, float]] = []
    lock_normal: list[dict[str, Any]] = []
    # The run with Fast DDS's event threads left under batch (runtime.demote_event_threads).
    from zo_msgs_py import runtime  # rclpy: only here, where the bench starts ROS runs anyway

    keep = {runtime.EVENT_THREADS_VAR: "keep"}
    lock_keep: list[dict[str, Any]] = []
    # Per process and iteration, from /proc over the middle of the first run of each kind.
    cpu: dict[str, dict[str, float]] = {}
    cpu_normal: dict[str, dict[str, float]] = {}
    cpu_keep: dict[str, dict[str, float]] = {}
    for ex in ("events", "single"):
        log(f"ring, {ex}")
        two, _ = ring(2, ex)
        _, alone = ring(3, ex)
        _, batched = ring(3, ex, fan=12)
        threes, lock[ex] = [], []
        # The single-threaded executor is the slow comparison: fewer, shorter runs.
        for _ in range(runs_n if ex == "events" else 1):
            log(f"ring and lockstep, {ex}")
            threes.append(ring(3, ex)[0])
            # The first default run also gives the CPU per process (cpu, below).
            lock[ex].append(launch(DEFAULT_DOC, k_lock if ex == "events" else 300,
                                   executor=ex,
                                   threads=cpu if ex == "events" and not cpu else None))
            if ex == "events":
                log("skeleton, and with the essential work")
                bare.append(skeleton(ex, k_lock, per_process=None if bare else bare_pp))
                essential.append(skeleton(ex, k_lock, essential=True,
                                          per_process=None if essential else essential_pp))
                if len(before) < 2:  # two rounds of the three: the bench stays short
                    before.append(skeleton(ex, k_lock, clock_subscribers=True))
                if not lock_normal:  # one round: batch gained 1.2-1.5x in every bench
                    log("skeleton and lockstep, normal scheduling")
                    bare_normal.append(skeleton(ex, k_lock, scheduling="normal"))
                    lock_normal.append(launch(DEFAULT_DOC, k_lock, scheduling="normal",
                                              threads=None if cpu_normal else cpu_normal))
                if not lock_keep:  # one round: its effect is within this host's noise
                    log("lockstep, event threads kept under batch")
                    lock_keep.append(launch(DEFAULT_DOC, k_lock, extra_env=keep,
                                            threads=cpu_keep))
        if ex == "events":
            for attempt in (1, 2):  # a failed run (none yet, 2026-12-24) gets one more
                log("the lockstep and its graphs taking turns")
                try:
                    turns = interleaved(k_turns)
                    break
                except (RunFailed, RuntimeError) as exc:
                    if attempt == 2:
                        raise
                    log(f"it failed, once more: {str(exc)[-300:]}")
        three = statistics.median(threes)
        ring_rate[ex], costs[ex] = three, (alone, batched)
        med = statistics.median(r["ips"] for r in lock[ex])
        each = ", ".join(f"{r['ips']:.1f}" for r in lock[ex])
        lines.append(f"| {ex} | {1e6 / two / 2:.0f} µs | {three:.0f} ({min(threes):.0f}–"
                     f"{max(threes):.0f}) | {alone * 1e6:.0f} / {batched * 1e6:.0f} µs "
                     f"| {med:.1f} | {each} | {med / three:.3f} |")
    ratio = statistics.median(r["ips"] for r in lock["events"]) / ring_rate["events"]
    lines += ["", f"Lockstep: the default scenario (7 agents, 9 processes, recording on), "
              f"{k_lock} iterations per run (300 with the single-threaded executor), its rate "
              f"from iteration 0 to the last step, as the skeleton's (the hub's "
              f"`stepped_seconds`; the run's end, the wait for the last messages in flight "
              f"and the bag's close, is not an iteration). First "
              f"goal: at least {GOAL:.2f} of the ring rate with the same executor; measured "
              f"{ratio:.3f} with the events executor: "
              f"{'met' if ratio >= GOAL else 'not met'}. The ring rate itself varies between "
              "runs on this machine (a shared virtual machine), so compare ratios taken in one "
              "run.", ""]

    cpu_ips = lock["events"][0]["ips"]
    total_ms = sum(v["cpu_ms"] for v in cpu.values())
    dds_ms = sum(v["dds_ms"] for v in cpu.values())
    wakeups = sum(v["wakeups"] for v in cpu.values())
    form = scenario.parse(DEFAULT_DOC).formation
    deliveries = deliveries_per_iteration(form.n, len(form.edges()))
    cores = os.cpu_count() or 1
    alone, batched = costs["events"]
    need = cores / (GOAL * ring_rate["events"]) / deliveries  # CPU s per delivery, all in
    bare_ips = statistics.median(b[0] for b in bare)
    bare_ms = statistics.median(b[1] for b in bare)
    old_ips = statistics.median(b[0] for b in before)
    old_ms = statistics.median(b[1] for b in before)
    lock_ips = statistics.median(r["ips"] for r in lock["events"])
    turn_ips = {name: interleave.pooled(t) for name, t in turns.items()}
    turn_lock = interleave.cycle_ratios(turns, "lockstep", "skeleton")
    goal_1 = interleave.quartiles(turn_lock)
    turn_ess = interleave.cycle_ratios(turns, "essential", "skeleton")
    turn_lock_ess = interleave.cycle_ratios(turns, "lockstep", "essential")
    lock_bare, lock_bare_each = paired([r["ips"] for r in lock["events"]], [b[0] for b in bare])
    lines += [f"The graph alone (`python -m bench.skeleton`: the same nine processes, "
              f"topics, types, QoS, executor and codecs, {deliveries} deliveries per iteration, "
              f"but callbacks that only count, no computation, recording or checks) runs at "
              f"{bare_ips:.0f} it/s (median of {len(bare)} runs of {k_lock} iterations, as "
              f"the lockstep's: "
              f"{', '.join(f'{b[0]:.0f}' for b in bare)}), "
              f"{bare_ips / ring_rate['events']:.3f} of the ring rate, and costs {bare_ms:.1f} ms "
              f"of CPU per iteration over the nine processes. Before the field and the agents "
              f"left /clock (`--clock-subscribers`: "
              f"{deliveries_per_iteration(form.n, len(form.edges()), clock=True)} deliveries), "
              f"the same graph ran at {old_ips:.0f} it/s "
              f"({', '.join(f'{b[0]:.0f}' for b in before)}) and cost {old_ms:.1f} ms, "
              f"alternating with the runs above.", "",
              f"Taken one after the other, each round's default run over its graph run "
              f"gave {lock_bare:.2f} (the median of the {len(bare)} rounds' ratios, "
              f"{_listed(lock_bare_each)}; the medians of the runs, {lock_ips:.1f} it/s over "
              f"{bare_ips:.0f}, give {lock_ips / bare_ips:.2f}), but this machine's speed "
              f"changes by up to 2× within seconds, so such runs compare two hosts. Goal 1 is "
              f"therefore measured with the three graphs run at once, taking turns on the "
              f"cores (`bench.interleave`, alone: `python -m bench.ratio`): the default "
              f"lockstep, the graph alone and the graph with the essential work (below), "
              f"{k_turns} iterations each, each on its own domain, one running for "
              f"{interleave.TURN:.2f} s while the others are stopped (SIGSTOP); each one's "
              f"rate is the iterations it began in its own turns of the span in which all "
              f"three stepped, and each cycle of three turns, within a second, gives one "
              f"ratio. Over their turns: the lockstep {turn_ips['lockstep']:.1f} it/s, the "
              f"graph alone {turn_ips['skeleton']:.1f}, with the essential work "
              f"{turn_ips['essential']:.1f}.", "",
              f"lockstep/skeleton: {goal_1[1]:.2f} (the median over {len(turn_lock)} cycles "
              f"of turns, quartiles {goal_1[0]:.2f}-{goal_1[2]:.2f}, of the lockstep's rate "
              f"in its turn over the graph's in the same cycle; goal 0.85: "
              f"{'met' if goal_1[1] >= 0.85 else 'not met'}).", ""]
    ess_ips = statistics.median(b[0] for b in essential)
    ess_bare, ess_bare_each = paired([b[0] for b in essential], [b[0] for b in bare])
    lock_ess, lock_ess_each = paired([r["ips"] for r in lock["events"]],
                                      [b[0] for b in essential])
    lines += [f"The same graph doing the product's essential work and nothing else "
              f"(`bench.skeleton --essential`: the hub records every message with the "
              f"product's recorder, the field evaluates f_k through the scenario's sensors, each "
              f"agent computes `agent_step` with certification) runs in turns at "
              f"{interleave.summary(turn_ess)} of the graph alone: that is as high as "
              f"lockstep/skeleton can go with this work, and the lockstep reaches "
              f"{interleave.summary(turn_lock_ess)} of it. Taken one after the other, it ran "
              f"at {ess_ips:.0f} it/s ({', '.join(f'{b[0]:.0f}' for b in essential)}, "
              f"alternating with the runs above), {ess_bare:.2f} of the graph alone (round by "
              f"round {_listed(ess_bare_each)}), and the lockstep at {lock_ess:.2f} of it "
              f"({_listed(lock_ess_each)}). Per process and iteration, the first lockstep "
              f"run against the first run of each graph (from `/proc`, sampled every 0.5 s, "
              f"over the middle of the run; *scheduled*: times a thread got a core, "
              f"preemptions included):", "",
              "| process | lockstep CPU ms | essential | skeleton | lockstep wake-ups | "
              "essential | skeleton | lockstep scheduled | essential | skeleton |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    lines += [_pp_row("hub", [cpu.get("hub")], [essential_pp.get("hub")], [bare_pp.get("hub")]),
              _pp_row("field", [cpu.get("field")], [essential_pp.get("field")],
                      [bare_pp.get("field")]),
              _pp_row("each agent (mean)", *[[d.get(r) for r in d if r.startswith("agent")]
                                              for d in (cpu, essential_pp, bare_pp)]), ""]
    section("1–2. in one process, the profile, the spin loop")
    inproc = inprocess_costs()
    lines += ["Python alone: the same three graphs in one process each, their callbacks "
              "called directly, message for message, without DDS (`python -m "
              "bench.inprocess`), CPU µs per iteration (the least of two alternating rounds "
              "of 1000 iterations):", "",
              "| graph | hub | field | 7 agents | total |", "|---|---|---|---|---|"]
    lines += [f"| {g} | {v['hub_us']:.0f} | {v['field_us']:.0f} | {v['agents_us']:.0f} | "
              f"{v['total_us']:.0f} |" for g, v in inproc.items()]
    lines += ["", f"Here the product's work beyond the essential is "
              f"{inproc['product']['total_us'] - inproc['essential']['total_us']:.0f} µs per "
              f"iteration and the essential work "
              f"{inproc['essential']['total_us'] - inproc['skeleton']['total_us']:.0f} µs; "
              "over DDS the same work costs several times as much, and the product's "
              "processes are scheduled several times as often per iteration (table above).",
              ""]
    per_delivery = total_ms * 1e-3 / deliveries
    nearer = "lone" if abs(per_delivery - alone) < abs(per_delivery - batched) else "batched"
    lines += [f"Why: one lockstep iteration of the default scenario has {deliveries} "
              f"deliveries (section 3 counts them) and costs {total_ms:.1f} ms of CPU over the "
              f"9 processes, {per_delivery * 1e6:.0f} µs per delivery with computation and "
              f"recording included (measured over the middle of the first lockstep run, "
              f"which went at {cpu_ips:.0f} it/s and kept the {cores} cores "
              f"{cpu_ips * total_ms * 1e-3 / cores:.0%} busy), so {cores} cores allow at most "
              f"{cores * 1e3 / total_ms:.0f} it/s: the lockstep is bound by CPU, the ring by "
              f"latency with cores idle. {GOAL:.2f} of the ring's {ring_rate['events']:.0f} "
              f"rounds/s would need at most {need * 1e6:.0f} µs of CPU per delivery, everything "
              f"included. A bare delivery costs {alone * 1e6:.0f} µs alone and "
              f"{batched * 1e6:.0f} µs in a batch of 12; the lockstep's processes wake "
              f"{wakeups:.0f} times per iteration ({wakeups / deliveries:.1f} per delivery; "
              f"voluntary context switches, all threads), and their all-in cost per delivery is "
              f"nearer the {nearer} figure. Even at the batched cost the deliveries alone would "
              f"take {deliveries * batched * 1e3:.1f} ms of CPU per iteration, "
              f"{batched / need:.0%} of the goal's budget; "
              + (f"the graph alone takes {bare_ms:.1f} ms, and the other "
                 f"{total_ms - bare_ms:.1f} ms come with the system's own work (the steps, "
                 f"the integration, recording, checks)." if total_ms >= bare_ms else
                 f"the graph alone took {bare_ms:.1f} ms in its runs, more than this run's "
                 f"whole iteration: the machine ran faster during this run than during "
                 f"those (compare the ring's range above)."), ""]

    def sched_row(name: str, graph: list[tuple[float, float]], runs: list[dict[str, Any]],
                  per: dict[str, dict[str, float]]) -> str:
        g = statistics.median(b[0] for b in graph)
        rates = [x["ips"] for x in runs]
        r = statistics.median(rates)
        return (f"| {name} | {g:.0f} ({', '.join(f'{b[0]:.0f}' for b in graph)}) | {r:.1f} "
                f"({', '.join(f'{x:.1f}' for x in rates)}) | "
                f"{paired(rates, [b[0] for b in graph])[0]:.2f} | "
                f"{sum(v['cpu_ms'] for v in per.values()):.1f} | "
                f"{sum(v['wakeups'] for v in per.values()):.0f} |")

    normal_ips = statistics.median(r["ips"] for r in lock_normal)
    keep_ips = statistics.median(r["ips"] for r in lock_keep)
    keep_runs = ", ".join(f"{r['ips']:.1f}" for r in lock_keep)
    keep_gain, keep_gain_each = paired([r["ips"] for r in lock["events"]],
                                        [r["ips"] for r in lock_keep])
    bare_normal_ips = statistics.median(b[0] for b in bare_normal)
    r_batch = lock_bare
    r_normal = paired([r["ips"] for r in lock_normal], [b[0] for b in bare_normal])[0]
    gap = ("leaves the ratio of the two about where it was" if abs(r_batch - r_normal) < 0.03
           else "the lockstep gains more, so the ratio of the two rises" if r_batch > r_normal
           else "the graph gains more, so the ratio of the two falls")
    lines += ["### Scheduling", "",
              "In lockstep `zo-launch` runs every node process under Linux `SCHED_BATCH` "
              "(`--scheduling batch`, the default; `zo_field.launch.children`), the graph above "
              "too. Under "
              "`SCHED_OTHER` (`--scheduling normal`) a thread woken by a message preempts the "
              "one running, so each publish of the hub's and the field's bursts handed the "
              "core to a reader woken for that one message; a batch thread preempts less "
              "often on wake-up, more bursts complete, and the readers find several messages "
              "at once. It does not end preemption: on Linux 6.18 here a trace of a default "
              "run (`perf record -e sched:sched_switch -a`) still showed the hub's main "
              "thread preempted about 650 times a second, mostly by Fast DDS's threads: the "
              "readers' listeners (`dds.shm.*`) and its own event thread (`dds.ev.*`), which "
              "a reliable writer wakes for each reader of each sample it writes. So, once the "
              "run has begun, each node under batch puts its event thread under `SCHED_IDLE` "
              "(`zo_msgs_py.runtime.demote_event_threads`; the graph above does too), where "
              "it never preempts on wake-up (not beyond "
              f"{children.DEMOTE_PER_CORE} node processes per core, where "
              "such a thread starved holding its participant's lock: "
              "`zo_field.launch.children`). Every node also leads a process group of its "
              "own in the launcher's session, as the graph's processes share the bench's: "
              "Linux schedules each session as an autogroup, a task group of its own, and "
              "with a session per node (until 2026-12-18) the publishers were switched out "
              "in the middle of their bursts for other groups' threads; in one session the "
              "lockstep ran 1.15× as fast (four alternating rounds of 1500 iterations on "
              "2026-12-18, not measured by this bench; `zo_field.launch.children`). "
              "Both policies, alternating in the runs above (it/s: median and runs; CPU and "
              "wake-ups per iteration over all nine processes, from `/proc` over the middle of "
              "the first run of each):", "",
              "| nodes' scheduling | graph alone it/s | lockstep it/s | lockstep/skeleton | "
              "CPU ms / iteration | wake-ups / iteration |", "|---|---|---|---|---|---|",
              sched_row("batch (default)", bare, lock["events"], cpu),
              sched_row("normal", bare_normal, lock_normal, cpu_normal), "",
              f"Batch over normal: the lockstep {lock_ips / normal_ips:.2f}×, the graph alone "
              f"{bare_ips / bare_normal_ips:.2f}×; batch {gap} ({r_batch:.2f} against "
              f"{r_normal:.2f}).", "",
              f"Batch with the event threads left under batch (`ZO_EVENT_THREADS=keep`, "
              f"{len(lock_keep)} run{'s' if len(lock_keep) > 1 else ''} after the first "
              f"round's): the lockstep {keep_ips:.1f} it/s ({keep_runs}) "
              f"against {lock_ips:.1f}; with the threads demoted the lockstep is "
              f"{keep_gain:.2f}× as fast (that round's run over it: "
              f"{_listed(keep_gain_each)}); "
              f"per iteration over the nine processes, over the middle of the first run of each, "
              f"{sum(v['cpu_ms'] for v in cpu_keep.values()):.1f} against {total_ms:.1f} ms "
              f"of CPU, and the threads got a core "
              f"{sum(v['slices'] for v in cpu_keep.values()):.0f} against "
              f"{sum(v['slices'] for v in cpu.values()):.0f} times.", ""]

    # profile
    log("profile")
    with tempfile.TemporaryDirectory() as prof:
        profiled = launch(DEFAULT_DOC, 300, profile=Path(prof))
        split = profile_split(Path(prof))
        hub_split = profile_split(Path(prof), [profiled["pids"]["hub"]])
        per_process = {name: product_functions(Path(prof), profiled["pids"][name])
                       for name in ("hub", "field", "agent_0")}
    record_share = hub_split["recording (mcap writer)"] / max(sum(hub_split.values()), 1e-9)
    total = sum(split.values())
    agents = [v for n, v in cpu.items() if n.startswith("agent")]

    def row(name: str, vals: list[dict[str, float]]) -> str:
        return (f"| {name} | {statistics.mean(v['cpu_ms'] for v in vals):.2f} | "
                f"{statistics.mean(v['dds_ms'] for v in vals):.2f} | "
                f"{statistics.mean(v['wakeups'] for v in vals):.0f} | "
                f"{statistics.mean(v['slices'] for v in vals):.0f} |")

    lines += ["### Where the time goes", "",
              "Per iteration of each process, from `/proc` over the middle of the first default "
              "run (no profiler): CPU of all threads, the part in Fast DDS's own threads (`dds.*`: "
              "receive, events), wake-ups (voluntary context switches) and times scheduled "
              "(a thread got a core: wake-ups and the resumptions after a preemption):", "",
              "| process | CPU ms / iteration | of which DDS threads | wake-ups / iteration | "
              "scheduled / iteration |", "|---|---|---|---|---|",
              row("hub", [cpu["hub"]]), row("field", [cpu["field"]]),
              row(f"each agent (mean of {len(agents)})", agents),
              f"| **all** | **{total_ms:.2f}** | **{dds_ms:.2f}** | **{wakeups:.0f}** |", "",
              "Split by kind (cProfile on process time, all 9 processes, 300 iterations; the "
              "profiler inflates the Python-level rows):", "",
              "| category | CPU s | share |", "|---|---|---|"]
    lines += [f"| {k} | {v:.2f} | {v / total:.0%} |" for k, v in
              sorted(split.items(), key=lambda kv: -kv[1]) if v > 0]
    lines += ["", "The product's own functions per process (the same profile; seconds over the "
              "300 iterations, including callees, and their own):", "",
              "| process | function | CPU s with callees | own CPU s |", "|---|---|---|---|"]
    lines += [f"| {name} | `{func}` | {ct:.3f} | {tt:.3f} |"
              for name, rows in per_process.items() for func, tt, ct in rows]
    lines += [""]

    # The spin loop and what an idle process costs (bench.spin).
    log("spin loop and idle wake-ups")
    from bench import spin

    per_message = spin.compare(2, _env())
    idle_rows = spin.idle_process(_env())
    lines += ["### The spin loop and idle wake-ups", "",
              "`python -m bench.spin`: one subscriber process takes bursts of 15 messages on "
              "15 topics, 4 ms apart (about an agent's inputs of one iteration), with callbacks "
              "that only count, spinning the events executor one event per `spin_once` (the "
              "loop `zo_msgs_py.runtime.spin` had) or `spin_until_future_complete` on a future "
              "that never completes, with a timeout (the loop it has); alternating, median of "
              "2 each. CPU of all the subscriber's threads per message:", "",
              "| spin | CPU µs per message |", "|---|---|"]
    lines += [f"| {way} | {us:.1f} |" for way, us in per_message.items()]
    lines += ["", f"until_timeout/spin_once: "
              f"{per_message['until_timeout'] / per_message['spin_once']:.2f}.", "",
              "An idle node process (15 raw subscriptions, no traffic) wakes for each return "
              "of the spin and each timer callback, and each wake costs the executor's own "
              "work: the spin timeout was 0.05 s and is 0.25 s; the agent's watchdog was a "
              "20 Hz timer and is at most 4 Hz.", "",
              "| spin timeout s | timer | CPU ms per second |", "|---|---|---|"]
    lines += [f"| {t:g} | {f'{hz:g} Hz' if hz else 'none'} | {ms:.2f} |"
              for t, hz, ms in idle_rows]
    lines += [""]

    # 3: scale
    section("3. scale")
    lines += scale_section(quick, log)

    # 4: recording
    r = lock["events"][0]
    sc = scenario.parse(DEFAULT_DOC)
    exp = expected_messages(sc, r["iterations"])
    # Statuses and logs are recorded too, in numbers the protocol does not fix.
    in_bag = r["messages"] - sum(r["topics"].get(t, {}).get("count", 0)
                                 for t in ("/diagnostics", "/rosout", "/parameter_events"))
    lines += ["## 4. Recording", "", "| published (protocol) | in the bag | lost | bag bytes / "
              "iteration | zstd compression | recorder's share of the hub's CPU (profiled) |",
              "|---|---|---|---|---|---|",
              f"| {exp} | {in_bag} | {exp - in_bag} | {r['bag_bytes_per_iteration']:.0f} | "
              f"{r['compression']:.2f} | {record_share:.0%} |", ""]

    # 5: simulator
    section("4–5. recording, the simulator, one agent's step")
    lines += ["## 5. Reference simulator", "",
              "Agent-iterations per second with certificates on the scale table's lattices "
              f"(best of {SIMULATOR_REPEATS} runs each), per-agent engine (what the nodes run, "
              "bit-exact: "
              "`agent_step` per agent) and batch engine (`zo_agent.core.batch`, every agent "
              "at once, equal to `agent_step` to 1e-12), measured one after the other:", "",
              "| n | agent engine | batch engine | batch / agent |", "|---|---|---|---|"]
    for rings in (1, 2, 3, 4, 5, 6):
        n, rate = simulator_rate(rings, 40 if quick else 100)
        _, fast = simulator_rate(rings, 100 if quick else 300, "batch")
        lines.append(f"| {n} | {rate:.0f} | {fast:.0f} | {fast / rate:.1f} |")
    import_s, compile_s, load_s = step_compile_cost()
    lines += ["", "### One agent's step", "",
              "`agent_step` (the float path of `zo_agent.core.scalar`, compiled by numba, which "
              "every node and the per-agent engine call) against the numpy reference it falls "
              "back to "
              "(`reference_step`), both with the slab certificate, for a formed neighbourhood "
              "with 12 sensed agents, µs per call (best of 5 × 300):", "",
              "| d | neighbours | agent_step | numpy reference | reference / agent_step |",
              "|---|---|---|---|---|"]
    lines += [f"| {d} | {m} | {fast_us:.1f} | {ref_us:.1f} | {ref_us / fast_us:.1f} |"
              for d, m, fast_us, ref_us in agent_step_cost()]
    lines += ["", f"What the compiled path costs a process (`bench.suite.step_compile_cost`): "
              f"importing numba {import_s:.2f} s; compiling the step with an empty cache "
              f"{compile_s:.1f} s, once per machine and source (`make` does it at install, "
              f"`zo-launch` and the tests before they start nodes); loading it from the cache "
              f"{load_s:.2f} s, which every agent process does before it joins DDS (a forked "
              "one has it from the fork server). Processes that never step (hub, field, tools) "
              "do not import numba."]
    t = time.perf_counter()
    sim.simulate(sc, iterations=k_lock)
    t_sim = time.perf_counter() - t
    t_dist = statistics.median(x["seconds"] for x in lock["events"])
    lines += ["", f"Default scenario, {k_lock} iterations: distributed {t_dist:.2f} s, "
              f"simulator {t_sim:.2f} s, ratio {t_dist / t_sim:.1f}.", ""]

    # 6: tracking quality
    section("6. tracking quality")
    lines += ["## 6. Tracking quality (reference simulator, 5 seeds)", "",
              "Steady state = the last third of the run. Readings per agent per iteration: "
              "1 for the paper's method, no formation and centralised; 0 (a gradient instead) "
              "for the exact oracle; 2 for the two-point estimator.", ""]
    other = copy.deepcopy(DEFAULT_DOC)
    other["name"] = "sinusoidal"
    other["field"] = {"kind": "sinusoidal", "scale": 1.0,
                      "path": {"kind": "circle", "centre": [0.0, 0.0], "radius": 10.0,
                               "speed": 0.05}}
    k_track = 1500 if quick else 3000
    for doc in (DEFAULT_DOC, other):
        # One worker process per core: the timing sections are over, and the runs are the
        # same in any number of processes (paper.run_seeds).
        table, _, _ = paper.run_seeds(scenario.parse(doc), list(range(5)), list(sim.METHODS),
                                      k_track, jobs=os.cpu_count() or 1)
        lines += [f"**{doc['name']}** ({doc['field']['kind']} field, {k_track} iterations)", "",
                  "| method | readings / agent-iteration | mean f − f* | mean ‖x̄ − x*‖ | "
                  "min distance |", "|---|---|---|---|---|"]
        for m, rows in table.items():
            lines.append(f"| {m} | {sim.METHODS[m][1]} | "
                         f"{np.mean([r['mean_error'] for r in rows]):.3g} | "
                         f"{np.mean([r['mean_centroid_distance'] for r in rows]):.3g} | "
                         f"{np.min([r['min_pairwise_distance'] for r in rows]):.3g} |")
        lines.append("")

    # 7: replay
    section("7. replay")
    rates = [1.0, 2.0, 5.0, 10.0] if quick else [1.0, 2.0, 5.0, 10.0, 20.0, 50.0]
    lines += ["## 7. Replay (zo-replay)", "", f"A recorded {REPLAY_ITERATIONS}-iteration "
              "default run replayed "
              "into one subscriber of every topic (recorded QoS):", "",
              "| rate | sent | received | lost |", "|---|---|---|---|"]
    for rate, sent, got in replay_loss(DEFAULT_DOC, rates):
        lines.append(f"| {rate:g}× | {sent} | {got} | {sent - got} |")
    lines.append("")

    probe_end = host_speed()
    t_end = time.monotonic()
    ends = [t for _, t in started[1:]] + [t_end]
    lines += ["## Duration", "",
              f"The whole bench: {(t_end - t_bench) / 60:.1f} minutes (the goal: under 20). "
              f"This host's speed changes by up to 2× within an hour; a fixed pure-Python loop "
              f"(`bench.suite.host_speed`, best of 3) took {probe_start:.2f} s at the start "
              f"and {probe_end:.2f} s at the end.", "",
              "| section | seconds |", "|---|---|"]
    lines += [f"| {name} | {end - t:.0f} |"
              for (name, t), end in zip(started, ends, strict=True)]
    lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="fewer runs and sizes")
    p.add_argument("--out", type=Path, default=Path("docs/benchmarks.md"))
    args = p.parse_args(argv)
    text = run(args.quick)
    args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
