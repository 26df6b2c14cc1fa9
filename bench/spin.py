"""The spin loop's cost per message: ``python -m bench.spin [ROUNDS]``.

One publisher process sends bursts of 15 PointStamped messages on 15 topics (about an
agent's inputs of one iteration) with the system's QoS, 4 ms apart; one subscriber process
takes them with raw callbacks that only count, spinning the events executor one of two
ways: ``spin_once`` per event (the loop :func:`zo_msgs_py.runtime.spin` had) or
``spin_until_future_complete`` on a future that never completes, with the same timeout
(the loop it has). It prints the subscriber's CPU per message (all its threads), both ways
alternately ROUNDS times (default 2), and the ratio of the medians.

It then measures what an idle node process costs (one node with 15 raw subscriptions and no
traffic, all threads, 4 s each): spinning with a timeout of 0.05 s (the loop's old
:data:`~zo_msgs_py.runtime.SPIN_TIMEOUT`) and 0.25 s (its new one), and with a timer of
20 Hz (the agent's old watchdog) or 4 Hz besides. Every return of the spin and every
timer callback costs a few hundred microseconds of the events executor's own work, so an
idle process's CPU is set by how often it wakes.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time

TOPICS = 15
BURSTS = 200
WAYS = ("spin_once", "until_timeout")


def _node(role: str, way: str) -> int:
    import rclpy
    from geometry_msgs.msg import PointStamped
    from rclpy.node import Node
    from rclpy.task import Future

    from zo_msgs_py import convert, qos, runtime

    rclpy.init()
    executor = runtime.make_executor("events")
    node = Node(f"bench_spin_{role}")
    executor.add_node(node)
    total = TOPICS * BURSTS
    try:
        if role == "pub":
            pubs = [node.create_publisher(PointStamped, f"/bench_spin/t{i}",
                                          qos.LOCKSTEP.profile) for i in range(TOPICS)]
            deadline = time.monotonic() + 30
            while (any(p.get_subscription_count() < 1 for p in pubs)
                   and time.monotonic() < deadline):
                executor.spin_once(timeout_sec=0.05)
            time.sleep(0.5)  # the subscriber's side of the match settles
            raw = convert.encode_point([1.0, 2.0], 1, 10**8)
            for _ in range(BURSTS):
                for p in pubs:
                    p.publish(raw)
                time.sleep(0.004)
            time.sleep(1.0)
            return 0
        got = [0]

        def count(_raw: bytes) -> None:
            got[0] += 1

        for i in range(TOPICS):
            node.create_subscription(PointStamped, f"/bench_spin/t{i}", count,
                                     qos.LOCKSTEP.profile, raw=True)
        never = Future()
        cpu0 = None
        deadline = time.monotonic() + 60
        while got[0] < total and time.monotonic() < deadline:
            if got[0] and cpu0 is None:
                cpu0 = time.process_time()
            if way == "spin_once":
                executor.spin_once(timeout_sec=0.05)
            else:
                executor.spin_until_future_complete(never, timeout_sec=0.05)
        if got[0] < total:
            print(f"bench_spin: {got[0]} of {total} messages", file=sys.stderr)
            return 1
        print(f"SPIN us_per_message={(time.process_time() - (cpu0 or 0.0)) / total * 1e6:.2f}")
        return 0
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


IDLE_CASES = ((0.05, None), (0.25, None), (0.25, 20.0), (0.25, 4.0))


def idle(seconds: float = 4.0) -> list[tuple[float, float | None, float]]:
    """(spin timeout s, timer Hz or None, CPU ms per second) of an idle node process."""
    import rclpy
    from geometry_msgs.msg import PointStamped
    from rclpy.node import Node
    from rclpy.task import Future

    from zo_msgs_py import qos, runtime

    rclpy.init()
    executor = runtime.make_executor("events")
    node = Node("bench_spin_idle")
    executor.add_node(node)
    out = []
    try:
        for i in range(TOPICS):
            node.create_subscription(PointStamped, f"/bench_spin_idle/t{i}", lambda _r: None,
                                     qos.LOCKSTEP.profile, raw=True)
        never = Future()
        for timeout, hz in IDLE_CASES:
            timer = runtime.steady_timer(node, 1.0 / hz, lambda: None) if hz else None
            cpu0, t0 = time.process_time(), time.monotonic()
            while time.monotonic() - t0 < seconds:
                executor.spin_until_future_complete(never, timeout_sec=timeout)
            out.append((timeout, hz, (time.process_time() - cpu0)
                        / (time.monotonic() - t0) * 1e3))
            if timer is not None:
                node.destroy_timer(timer)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return out


def measure(way: str, env: dict[str, str]) -> float:
    """CPU µs per message of the subscriber spinning ``way``."""
    cmd = [sys.executable, "-m", "bench.spin", "--role"]
    sub = subprocess.Popen([*cmd, "sub", way], env=env, stdout=subprocess.PIPE, text=True)
    try:
        subprocess.run([*cmd, "pub", way], env=env, timeout=90, check=True)
        out = sub.communicate(timeout=90)[0]
    finally:
        if sub.poll() is None:
            sub.kill()
            sub.wait()
    for line in out.splitlines():
        if line.startswith("SPIN us_per_message="):
            return float(line.split("=")[1])
    raise RuntimeError(f"bench_spin: the subscriber printed no result: {out!r}")


def idle_process(env: dict[str, str],
                 seconds: float = 4.0) -> list[tuple[float, float | None, float]]:
    """:func:`idle` in a process of its own (rclpy is initialised once per process)."""
    out = subprocess.run([sys.executable, "-m", "bench.spin", "--idle", str(seconds)], env=env,
                         capture_output=True, text=True, timeout=120, check=True).stdout
    rows = []
    for line in out.splitlines():
        if line.startswith("IDLE "):
            f = dict(kv.split("=") for kv in line[5:].split())
            rows.append((float(f["timeout"]), float(f["timer_hz"]) or None,
                         float(f["ms_per_s"])))
    return rows


def compare(rounds: int = 2, env: dict[str, str] | None = None) -> dict[str, float]:
    """Median CPU µs per message each way, alternating ``rounds`` times."""
    env = env or dict(os.environ)
    runs: dict[str, list[float]] = {w: [] for w in WAYS}
    for _ in range(rounds):
        for way in WAYS:
            runs[way].append(measure(way, env))
    return {w: statistics.median(v) for w, v in runs.items()}


def main(argv: list[str]) -> int:
    if len(argv) > 1 and argv[1] == "--role":
        return _node(argv[2], argv[3])
    if len(argv) > 1 and argv[1] == "--idle":
        for timeout, hz, ms in idle(float(argv[2]) if len(argv) > 2 else 4.0):
            print(f"IDLE timeout={timeout} timer_hz={hz or 0} ms_per_s={ms:.2f}")
        return 0
    from bench.suite import _env

    res = compare(int(argv[1]) if len(argv) > 1 else 2, _env())
    for way, us in res.items():
        print(f"{way}: {us:.1f} µs of CPU per message")
    print(f"until_timeout/spin_once: {res['until_timeout'] / res['spin_once']:.2f}")
    for timeout, hz, ms in idle_process(_env()):
        timer = f" and a {hz:g} Hz timer" if hz else ""
        print(f"idle node, spin timeout {timeout:g} s{timer}: {ms:.2f} ms of CPU per second")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
