"""The lockstep's graph with nothing but the messages: an upper bound on its rate.

``python -m zo_field.bench_skeleton ROLE ITERATIONS`` with ROLE ``hub``, ``field`` or
``agent_I``: nine processes (for the default scenario) with the system's topics, message
types, QoS, executor, raw codecs (:mod:`zo_msgs_py.convert`) and ``/clock`` subscriptions
(``use_sim_time``), so exactly the deliveries of a real iteration, but callbacks that only
count: no estimate, no formation term, no integration, no recording, no checks. The hub
publishes every pose, range reading and ``/clock`` of iteration k, the field answers each
pose with its measurement (and the ground truth once per iteration), each agent sends its
telemetry and command once it has all its inputs of k, and the hub starts k + 1 when it
has every command. After ITERATIONS the hub prints
``SKELETON iterations=K seconds=S cpu_s=C`` (C: its CPU over those S seconds) and exits;
the bench ends the others (SIGINT), and each prints ``SKELETON iterations=K cpu_s=C``:
the iterations it answered and its CPU from its first input to its last answer. Nodes
say ``ready`` on ``/skeleton/ready`` once their endpoints are matched, and the hub starts
when all have.
"""

from __future__ import annotations

import sys
import time
from collections import defaultdict

import numpy as np
import rclpy
from geometry_msgs.msg import PointStamped, PoseArray, TwistStamped
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, Temperature
from std_msgs.msg import String

from zo_field import scenario
from zo_msgs_py import convert, qos, runtime, topics

READY = "/skeleton/ready"


def _node(name: str) -> Node:
    return Node(name, parameter_overrides=[Parameter("use_sim_time", value=True)])


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    role, iterations = argv[1], int(argv[2])
    sc = scenario.load(scenario.builtin("default"))
    n, d, nbs = sc.n, sc.dimension, sc.formation.neighbours
    dt_ns = convert.dt_nanoseconds(sc.dt)
    if not (role in ("hub", "field") or (role.startswith("agent_") and role[6:].isdigit()
                                         and int(role[6:]) < n)):
        print(f"bench_skeleton: role must be hub, field or agent_0 … agent_{n - 1}, got "
              f"{role!r}", file=sys.stderr)
        return 2
    rclpy.init(args=argv)
    executor = runtime.make_executor()
    node = _node(f"skeleton_{role}")
    ready = runtime.Readiness()
    state: dict[str, object] = {"done": False}
    x = np.zeros(d)

    def sub(msg_type: type, topic: str, callback, expect: int = 1) -> None:  # type: ignore[no-untyped-def]
        s = node.create_subscription(msg_type, topic, callback, qos.LOCKSTEP, raw=True)
        ready.expect_publishers(s, expect)

    def pub(msg_type: type, topic: str, expect: int):  # type: ignore[no-untyped-def]
        p = node.create_publisher(msg_type, topic, qos.LOCKSTEP)
        ready.expect_subscribers(p, expect)
        return p

    if role == "hub":
        poses = [pub(PointStamped, topics.pose(i), 2 + len(nbs[i])) for i in range(n)]
        proxs = [pub(PoseArray, topics.proximity(i), 1) for i in range(n)]
        clock = node.create_publisher(Clock, topics.CLOCK, qos.CLOCK)
        have = [False] * n
        rel = np.zeros((len(nbs[0]), d))
        seen: set[str] = set()
        k_now = [-1]

        def publish(k: int) -> None:
            k_now[0] = k
            have[:] = [False] * n
            for p in poses:
                p.publish(convert.encode_point(x, k, dt_ns))
            for i, p in enumerate(proxs):
                p.publish(convert.encode_proximity(rel, k, dt_ns, i))
            clock.publish(convert.encode_clock(k, dt_ns))

        def on_command(i: int, raw: bytes) -> None:
            k, _ = convert.decode_command(raw, d, sc.dt, dt_ns)
            if k != k_now[0] or have[i]:
                return
            have[i] = True
            if all(have):
                if k + 1 >= iterations:
                    state["done"] = True
                    state["seconds"] = time.monotonic() - float(state["t0"])  # type: ignore[arg-type]
                    state["cpu"] = time.process_time() - float(state["cpu0"])  # type: ignore[arg-type]
                else:
                    publish(k + 1)

        def ignore(_raw: bytes) -> None:
            pass

        for i in range(n):
            sub(TwistStamped, topics.command(i), lambda raw, i=i: on_command(i, raw))
            sub(Temperature, topics.measurement(i), ignore)
            sub(JointState, topics.telemetry(i), ignore)
        sub(PointStamped, topics.FIELD_MINIMISER, ignore)
        sub(Temperature, topics.FIELD_MIN_VALUE, ignore)
        def on_ready(msg: String) -> None:
            seen.add(msg.data)

        node.create_subscription(String, READY, on_ready, 64)

        executor.add_node(node)
        others = {"field", *(f"agent_{i}" for i in range(n))}
        deadline = time.monotonic() + 60
        while (ready.missing() or seen < others) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        if ready.missing() or seen < others:
            print(f"bench_skeleton: not ready: {ready.missing()}, heard {sorted(seen)}",
                  file=sys.stderr)
            runtime.shutdown(executor, [node])
            return 1
        state["t0"], state["cpu0"] = time.monotonic(), time.process_time()
        publish(0)
        runtime.spin(executor, done=lambda: bool(state["done"]))
        print(f"SKELETON iterations={iterations} seconds={state['seconds']:.3f} "
              f"cpu_s={state['cpu']:.3f}", flush=True)
        runtime.shutdown(executor, [node])
        return 0

    announce = node.create_publisher(String, READY, 64)
    started = [False]  # the first input arrived: stop announcing
    # CPU from the first input to the last answer, and the iterations answered.
    cpu = {"first": 0.0, "last": 0.0, "done": 0}

    def answered() -> None:
        cpu["last"] = time.process_time()
        cpu["done"] += 1
    if role == "field":
        meas = [pub(Temperature, topics.measurement(i), 2 + len(nbs[i])) for i in range(n)]
        minimiser = pub(PointStamped, topics.FIELD_MINIMISER, 1)
        min_value = pub(Temperature, topics.FIELD_MIN_VALUE, 1)
        announced = [-1]

        def on_pose(i: int, raw: bytes) -> None:
            if not started[0]:
                started[0], cpu["first"] = True, time.process_time()
            k, _ = convert.decode_point(raw, d, dt_ns)
            meas[i].publish(convert.encode_scalar(0.0, k, dt_ns))
            if k > announced[0]:
                announced[0] = k
                minimiser.publish(convert.encode_point(x, k, dt_ns))
                min_value.publish(convert.encode_scalar(0.0, k, dt_ns))
                answered()

        for i in range(n):
            sub(PointStamped, topics.pose(i), lambda raw, i=i: on_pose(i, raw))
    else:
        i = int(role[6:])
        cmd = pub(TwistStamped, topics.command(i), 1)
        tel = pub(JointState, topics.telemetry(i), 1)
        need = 2 * (1 + len(nbs[i])) + 1
        count: defaultdict[int, int] = defaultdict(int)
        values = dict.fromkeys(topics.TELEMETRY_SCALARS, 0.0)

        def on_input(raw: bytes, decode) -> None:  # type: ignore[no-untyped-def]
            if not started[0]:
                started[0], cpu["first"] = True, time.process_time()
            k = decode(raw)
            count[k] += 1
            if count[k] == need:
                del count[k]
                tel.publish(convert.encode_telemetry(values, x, x, k, dt_ns, i))
                cmd.publish(convert.encode_command(x, k, sc.dt, dt_ns))
                answered()

        def pose_k(raw: bytes) -> int:
            return convert.decode_point(raw, d, dt_ns)[0]

        def scalar_k(raw: bytes) -> int:
            return convert.decode_scalar(raw, dt_ns)[0]

        def prox_k(raw: bytes) -> int:
            return convert.decode_proximity(raw, d, dt_ns)[0]

        for j in (i, *nbs[i]):
            sub(PointStamped, topics.pose(j), lambda raw: on_input(raw, pose_k))
            sub(Temperature, topics.measurement(j), lambda raw: on_input(raw, scalar_k))
        sub(PoseArray, topics.proximity(i), lambda raw: on_input(raw, prox_k))

    executor.add_node(node)

    def heartbeat() -> None:
        if started[0]:
            timer.cancel()
        elif not ready.missing():
            announce.publish(String(data=role))

    timer = runtime.steady_timer(node, 0.2, heartbeat)
    runtime.spin(executor)
    runtime.shutdown(executor, [node])
    print(f"SKELETON iterations={cpu['done']} cpu_s={cpu['last'] - cpu['first']:.3f}",
          flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
