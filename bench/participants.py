"""What idle participants cost: N processes that each hold one node and do nothing.

``python -m bench.participants N [N ...] [--seconds S] [--endpoints E]
[--discovery server|localhost]`` forks N processes from this one (rclpy imported once, as
``zo-launch --fork-server`` does);
each creates its own participant with one node of E publishers and E subscriptions on
topics of its own (``/idle_i/t_j``, each subscription matched only by its own node's
publisher), says it is ready, and spins, receiving nothing. Discovery is through a Fast DDS
discovery server (the launcher's, :class:`zo_field.launch.discovery.DiscoveryServer`) and
topic data over UDP (``fastdds_udp.xml``), as in a large ``zo-launch`` run; or simple
discovery on this host. For S seconds from the first fork it samples, every 5 s, the CPU
of the N processes (all threads, and Fast DDS's ``dds.*`` threads apart) and of the
server, and prints one line per window::

    PARTICIPANTS n=100 t=5.0-10.1 ready=100 cores=1.62 dds=1.21 server=0.12

and then how long they were busy (:func:`settling`) and what that cost::

    PARTICIPANTS n=100 busy_until=40.9 cpu_s=49.3 mean_cores=1.21

Nothing is published: what the processes spend is discovery's and the middleware's own
upkeep, the floor under any run of that many processes. On this 2-core host it is why
127 separate agents start in about a minute and a half (``docs/ros_graph.md``, "More than
100 processes on one host").
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

import rclpy
from geometry_msgs.msg import PointStamped
from rclpy.node import Node

from bench.suite import DOMAIN, _process_cpu, _threads
from zo_field.launch import discovery
from zo_msgs_py import environment, qos, runtime

#: Seconds of one sampling window.
WINDOW = 5.0


def _child(index: int, env: dict[str, str], endpoints: int, ready_fd: int) -> None:
    """One idle participant, its DDS settings from ``env``; never returns."""
    code = 0
    os.environ.update(env)  # read by rmw as the participant is created
    rclpy.init()
    node = Node(f"idle_{index}")
    try:
        for j in range(endpoints):
            topic = f"/idle_{index}/t_{j}"
            node.create_publisher(PointStamped, topic, qos.LOCKSTEP.profile)
            node.create_subscription(PointStamped, topic, lambda _m: None, qos.LOCKSTEP.profile)
        os.write(ready_fd, b"r")
        executor = runtime.make_executor()
        executor.add_node(node)
        stop = runtime.StopSignals()
        runtime.spin(executor, lambda: stop.received is not None)
    except Exception as exc:  # reported to the parent by the exit status
        print(f"idle_{index}: {exc!r}", file=sys.stderr)
        code = 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        os._exit(code)


def _stop(pids: list[int]) -> None:
    """SIGINT to every child, SIGKILL to those still there after 10 s."""
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGINT)
    deadline = time.monotonic() + 10
    left = set(pids)
    while left and time.monotonic() < deadline:
        for pid in list(left):
            with contextlib.suppress(ChildProcessError):
                if os.waitpid(pid, os.WNOHANG)[0]:
                    left.discard(pid)
        time.sleep(0.05)
    for pid in left:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
        with contextlib.suppress(ChildProcessError):
            os.waitpid(pid, 0)


def measure(n: int, seconds: float, endpoints: int = 10, use_server: bool = True,
            domain: int = DOMAIN) -> list[dict[str, float]]:
    """Fork ``n`` idle participants; one dict per window of about :data:`WINDOW` s (its
    start ``t0`` and end ``t`` in seconds from the first fork, children ``ready`` by then,
    ``cores`` and ``dds`` cores of the children over it, ``server`` cores)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env = environment.fastdds_profile(env, "udp" if use_server else "shm")[0]
    server = None
    with tempfile.TemporaryDirectory(prefix="bench_participants_") as tmp:
        if use_server:
            server = discovery.DiscoveryServer(Path(tmp) / "server.log")
            env = discovery.client_env(env, server.address)
        ready_r, ready_w = os.pipe()
        os.set_blocking(ready_r, False)
        pids: list[int] = []
        rows: list[dict[str, float]] = []
        try:
            t0 = time.monotonic()
            for i in range(n):
                pid = os.fork()
                if pid == 0:
                    os.close(ready_r)
                    _child(i, env, endpoints, ready_w)
                pids.append(pid)
            os.close(ready_w)
            ready = 0

            def sample() -> tuple[float, float, float, float]:
                """(when, CPU s of the children, of their dds.* threads, of the server)."""
                tot = dds = 0.0
                for pid in pids:
                    with contextlib.suppress(OSError):
                        dds += _threads(pid)[1]
                    tot += _process_cpu(pid) or 0.0  # the ended threads' time included
                srv = _process_cpu(server.proc.pid) if server else 0.0
                return time.monotonic(), tot, dds, srv or 0.0

            # Windows end every WINDOW s from the first fork, but each is measured over the
            # time between its two samples: on 2 busy cores this process may wake late.
            # Before the first fork: the children's CPU is nil (a forked process starts at 0).
            last = (t0, 0.0, 0.0, _process_cpu(server.proc.pid) or 0.0 if server else 0.0)
            while last[0] - t0 + WINDOW <= seconds + 0.5:
                end = last[0] + WINDOW
                while time.monotonic() < end:
                    with contextlib.suppress(BlockingIOError):
                        ready += len(os.read(ready_r, 4096))
                    time.sleep(0.05)
                now = sample()
                span = now[0] - last[0]
                rows.append({"t0": last[0] - t0, "t": now[0] - t0, "ready": ready,
                             "cores": (now[1] - last[1]) / span,
                             "dds": (now[2] - last[2]) / span,
                             "server": (now[3] - last[3]) / span})
                last = now
        finally:
            _stop(pids)
            os.close(ready_r)
            if server:
                server.stop()
    return rows


#: Cores below which the children count as settled.
SETTLED = 0.1


def settling(rows: list[dict[str, float]]) -> tuple[float, float]:
    """(seconds from the first fork to the end of the last window at :data:`SETTLED`
    cores or more, CPU seconds of the children until then). One window's figure can be
    off, as the kernel brings a running thread's time up to date late (on this host a
    5 s window showed more than its 2 cores, after a window that showed less); their sum
    is not."""
    busy = [r for r in rows if r["cores"] >= SETTLED]
    if not busy:
        return 0.0, 0.0
    until = busy[-1]["t"]
    return until, sum(r["cores"] * (r["t"] - r["t0"]) for r in rows if r["t"] <= until)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.participants",
                                     description=(__doc__ or "").split("\n")[0])
    parser.add_argument("n", type=int, nargs="+", help="processes (each one participant)")
    parser.add_argument("--seconds", type=float, default=45.0,
                        help="how long to sample from the first fork (default 45)")
    parser.add_argument("--endpoints", type=int, default=10,
                        help="publishers, and as many subscriptions, per node (default 10)")
    parser.add_argument("--discovery", choices=("server", "localhost"), default="server")
    parser.add_argument("--domain", type=int, default=DOMAIN,
                        help=f"ROS domain of the participants (default {DOMAIN})")
    args = parser.parse_args(argv)
    for n in args.n:
        if n < 1:
            parser.error(f"N must be at least 1, got {n}")
    if args.seconds < WINDOW:
        parser.error(f"--seconds must be at least {WINDOW:g}, got {args.seconds:g}")
    for n in args.n:
        rows = measure(n, args.seconds, args.endpoints, args.discovery == "server",
                       args.domain)
        for r in rows:
            print(f"PARTICIPANTS n={n} t={r['t0']:.1f}-{r['t']:.1f} ready={r['ready']} "
                  f"cores={r['cores']:.2f} dds={r['dds']:.2f} server={r['server']:.2f}",
                  flush=True)
        until, cpu = settling(rows)
        print(f"PARTICIPANTS n={n} busy_until={until:.1f} cpu_s={cpu:.1f} "
              f"mean_cores={cpu / until if until else 0.0:.2f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
