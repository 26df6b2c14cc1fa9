"""Middleware limit for the lockstep: a closed ring of processes passing one message.

``python -m zo_field.bench_ring ROLE N_ROLES SECONDS`` — role 0 starts a token on
``/ring/hop_0``; role r forwards what arrives on ``/ring/hop_r`` to
``/ring/hop_(r+1 mod N)``; role 0
counts the rounds for SECONDS and prints ``RING rounds=R seconds=S cpu_s=C``, where C is
role 0's CPU time (all its threads) over those seconds: one take, one callback and one
publish per round, the cost of one hop. With N = 2 a round
is a ping-pong, so half its period is the one-hop pub→sub latency. Same message type
(``PointStamped``), QoS (:data:`zo_msgs_py.qos.LOCKSTEP`) and executor as the system.
"""

from __future__ import annotations

import sys
import time

import rclpy
from geometry_msgs.msg import PointStamped
from rclpy.node import Node

from zo_msgs_py import qos, runtime


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    role, n_roles, seconds = int(argv[1]), int(argv[2]), float(argv[3])
    rclpy.init(args=argv)
    executor = runtime.make_executor()
    node = Node(f"ring_{role}")
    out = node.create_publisher(PointStamped, f"/ring/hop_{(role + 1) % n_roles}", qos.LOCKSTEP)
    state = {"rounds": 0, "t0": 0.0, "cpu0": 0.0, "done": False}

    def on_msg(msg: PointStamped) -> None:
        if role == 0:
            state["rounds"] += 1
            if time.monotonic() - state["t0"] >= seconds:
                state["done"] = True
                return
            msg.point.x += 1.0
        out.publish(msg)

    sub = node.create_subscription(PointStamped, f"/ring/hop_{role}", on_msg, qos.LOCKSTEP)
    executor.add_node(node)
    try:
        # Wait (deadline, no fixed sleep) until the ring is closed: every hop matched.
        deadline = time.monotonic() + 30
        while (out.get_subscription_count() < 1 or sub.get_publisher_count() < 1) \
                and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        if role == 0:
            # Matched here does not mean matched everywhere: resend until a round returns.
            state["t0"] = time.monotonic()
            while state["rounds"] == 0 and time.monotonic() - state["t0"] < 30:
                out.publish(PointStamped())
                end = time.monotonic() + 0.2
                while state["rounds"] == 0 and time.monotonic() < end:
                    executor.spin_once(timeout_sec=0.05)
            # Drain duplicate tokens: keep exactly one in flight from now on.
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
