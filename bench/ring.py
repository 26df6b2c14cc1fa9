"""Middleware limit for the lockstep: a closed ring of processes passing a token.

``python -m bench.ring ROLE N_ROLES SECONDS [FAN]`` — role r forwards what
arrives on ``/ring/hop_r/b`` to ``/ring/hop_(r+1 mod N)/b``, for b < FAN (default 1).
Role 0 starts the token, a burst of FAN messages (one per b), and waits for all FAN of
a burst before it sends the next; it counts the rounds for SECONDS and prints
``RING rounds=R seconds=S cpu_s=C``, where C is role 0's CPU time (all its threads) over
those seconds. Per round, role 0 takes FAN messages, runs FAN Python callbacks and
publishes FAN messages, so C / (R · FAN) is the CPU of one delivery (take, callback,
publish): with FAN = 1 the process sleeps between deliveries, as in a lockstep hop;
with FAN = 12 (an agent's inputs of one iteration) they arrive together. With N = 2 a
round is a ping-pong, so half its period is the one-hop pub→sub latency.

Each (re)started token carries a generation number in ``point.y``; role 0 drops older
ones, so exactly one burst circulates even if a start-up token was resent. Same message
type (``PointStamped``), QoS (:data:`zo_msgs_py.qos.LOCKSTEP`) and executor as the system.
"""

from __future__ import annotations

import functools
import sys
import time

import rclpy
from geometry_msgs.msg import PointStamped
from rclpy.node import Node

from zo_msgs_py import qos, runtime


def main(argv: list[str] | None = None) -> int:
    """One role of the ring. Long on purpose: the whole probe in one screen, its timing
    loop inline, so that what is measured is what is read."""
    argv = sys.argv if argv is None else argv
    role, n_roles, seconds = int(argv[1]), int(argv[2]), float(argv[3])
    fan = int(argv[4]) if len(argv) > 4 else 1
    if n_roles < 2 or not 0 <= role < n_roles or fan < 1:
        print(f"bench_ring: need 0 ≤ ROLE < N_ROLES, N_ROLES ≥ 2, FAN ≥ 1; got role {role}, "
              f"{n_roles} roles, fan {fan}", file=sys.stderr)
        return 2
    rclpy.init(args=argv)
    executor = runtime.make_executor()
    node = Node(f"ring_{role}")
    nxt = (role + 1) % n_roles
    outs = [node.create_publisher(PointStamped, f"/ring/hop_{nxt}/b{b}", qos.LOCKSTEP.profile)
            for b in range(fan)]
    state = {"rounds": 0, "got": 0, "generation": 0.0, "t0": 0.0, "cpu0": 0.0,
             "done": False}

    def send() -> None:
        msg = PointStamped()
        msg.point.y = state["generation"]
        for out in outs:
            out.publish(msg)

    def on_msg(b: int, msg: PointStamped) -> None:
        if role != 0:
            outs[b].publish(msg)
            return
        if msg.point.y != state["generation"]:
            return  # a stale start-up token
        state["got"] += 1
        if state["got"] < fan:
            return
        state["got"] = 0
        state["rounds"] += 1
        if time.monotonic() - state["t0"] >= seconds:
            state["done"] = True
            return
        send()

    subs = [node.create_subscription(PointStamped, f"/ring/hop_{role}/b{b}",
                                     functools.partial(on_msg, b), qos.LOCKSTEP.profile)
            for b in range(fan)]
    executor.add_node(node)
    try:
        # Wait (deadline, no fixed sleep) until the ring is closed: every hop matched.
        deadline = time.monotonic() + 30
        while (any(o.get_subscription_count() < 1 for o in outs)
               or any(s.get_publisher_count() < 1 for s in subs)) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        if role == 0:
            # Matched here does not mean matched everywhere: restart (a new generation)
            # until a round returns.
            start = time.monotonic()
            while state["rounds"] == 0 and time.monotonic() - start < 30:
                state["generation"] += 1.0
                state["got"] = 0
                state["t0"] = time.monotonic()
                send()
                end = time.monotonic() + 0.2
                while state["rounds"] == 0 and time.monotonic() < end:
                    executor.spin_once(timeout_sec=0.05)
            state["rounds"] = 0
            state["t0"] = time.monotonic()
            state["cpu0"] = time.process_time()
        runtime.spin(executor, done=lambda: bool(state["done"]))
        if role == 0:
            dt = time.monotonic() - float(state["t0"])
            cpu = time.process_time() - float(state["cpu0"])
            print(f"RING rounds={state['rounds']} seconds={dt:.3f} cpu_s={cpu:.3f}", flush=True)
    finally:
        runtime.shutdown(executor, [node])
    return 0


if __name__ == "__main__":
    sys.exit(main())
