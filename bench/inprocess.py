"""The Python work of one lockstep iteration, without the middleware:
``python -m bench.inprocess [ITERATIONS] [ROUNDS]``.

Every node of the default scenario, the product's (hub, field, seven agents) or the
skeleton's (:mod:`bench.skeleton`), is created in this one process, and their publishers
hand each message straight to the subscription callbacks of its topic instead of to DDS.
So a run is the lockstep's callbacks, message for message in the order of a quiet machine,
with no delivery, no executor, no other process and no scheduling: what is left is what
Python does per iteration, per node, measured with ``time.thread_time`` around each
callback. The difference between the product's graph and the skeleton's is the product's
own work (recording, checks, the estimate, the formation term, the markers); a third
graph, the skeleton with ``--essential`` (:mod:`bench.skeleton`), does only the part of it
no implementation can leave out. Over DDS the lockstep pays the same work several times
over, because there each callback runs between other processes, with cold caches.

It prints one line per graph and round (the three alternate, ROUNDS times, default 2):
``INPROCESS graph=product hub_us=… field_us=… agents_us=… total_us=…``, CPU microseconds
per iteration over ITERATIONS (default 2000) after 200 of warm-up. Nothing leaves the
process: the nodes join a DDS domain of their own, and no endpoint ever matches.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict, deque
from collections.abc import Callable
from pathlib import Path

WARM_UP = 200
#: The product's nodes, the skeleton's, and the skeleton's doing the product's essential work.
GRAPHS = ("product", "skeleton", "essential")


def _wire(nodes: dict[str, list]) -> tuple[deque, Callable[[], None], dict[str, float]]:  # type: ignore[type-arg]
    """Route every publisher of ``nodes`` (role → nodes) to the subscriptions of its topic;
    returns the message queue, the function that delivers it, and CPU seconds per role."""
    subs: defaultdict[str, list[tuple[str, Callable[[bytes], None]]]] = defaultdict(list)
    queue: deque[tuple[str, bytes]] = deque()
    for role, group in nodes.items():
        for node in group:
            for s in node.subscriptions:
                subs[s.topic_name].append((role, s.callback))
            for p in node.publishers:
                p.publish = lambda data, topic=p.topic_name: queue.append((topic, data))
    cpu: dict[str, float] = defaultdict(float)

    def deliver() -> None:
        topic, data = queue.popleft()
        for role, callback in subs.get(topic, ()):
            t = time.thread_time()
            callback(data)
            cpu[role] += time.thread_time() - t

    return queue, deliver, cpu


def measure(graph: str, iterations: int) -> tuple[dict[str, float], int, object]:
    """CPU microseconds per iteration of each role of ``graph`` (``product`` or
    ``skeleton``) over ``iterations`` after the warm-up; the last iteration reached; and
    the product hub's positions then (None for the skeleton)."""
    import rclpy
    from rclpy.parameter import Parameter

    from zo_field.world import scenario
    from zo_msgs_py import topics

    path = scenario.builtin("default")
    sc = scenario.load(path)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    nodes: dict[str, list] = {}  # type: ignore[type-arg]
    total = WARM_UP + iterations
    with tempfile.TemporaryDirectory() as tmp:
        if graph == "product":
            from zo_agent.core import scalar
            from zo_agent.ros.node import AgentNode
            from zo_field.launch.launcher import node_parameters
            from zo_field.ros.field_node import FieldNode
            from zo_field.ros.hub import HubNode

            params = node_parameters(sc, Path(path), Path(tmp) / "bag", total + 1, 5.0)

            def given(fqn: str) -> list[Parameter]:
                return [Parameter(k, value=v)
                        for k, v in params[fqn]["ros__parameters"].items()]

            scalar.warm_up()
            hub = HubNode(context=ctx, parameter_overrides=given("/" + topics.HUB_NODE))
            nodes = {"hub": [hub], "field": [FieldNode(context=ctx, parameter_overrides=given(
                "/" + topics.FIELD_NODE))], "agents": [
                AgentNode(i, context=ctx, parameter_overrides=given(topics.agent_node_fqn(i)))
                for i in range(sc.n)]}

            def k() -> int:
                return hub.lockstep.k

            def start() -> None:
                hub.publish_iteration(0)
        else:
            from bench import skeleton

            work = graph == "essential"
            skel = skeleton._Hub(sc, total + 1, context=ctx, essential=work)
            nodes = {"hub": [skel], "field": [skeleton._Field(sc, context=ctx, essential=work)],
                     "agents": [skeleton._Agent(sc, i, context=ctx, essential=work)
                                for i in range(sc.n)]}

            def k() -> int:
                return skel.k

            def start() -> None:
                skel.publish(0)
        queue, deliver, cpu = _wire(nodes)
        start()
        while queue and k() < WARM_UP:
            deliver()
        cpu.clear()
        while queue and k() < total:
            deliver()
        done = k() - WARM_UP
        if done < iterations:
            raise RuntimeError(f"the {graph} graph stalled at iteration {k()}")
        out = {role: cpu[role] / done * 1e6 for role in nodes}
        last, positions = k(), None
        if graph == "product":
            positions = hub.lockstep.x.copy()
            hub.close()
        for group in nodes.values():
            for node in group:
                node.destroy_node()
    rclpy.try_shutdown(context=ctx)
    return out, last, positions


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    if len(argv) > 2 and argv[1] == "--graph":  # one measurement, in a process of its own
        us, _, _ = measure(argv[2], int(argv[3]))
        print(f"INPROCESS graph={argv[2]} " + " ".join(f"{r}_us={v:.1f}" for r, v in us.items())
              + f" total_us={sum(us.values()):.1f}", flush=True)
        return 0
    iterations = int(argv[1]) if len(argv) > 1 else 2000
    rounds = int(argv[2]) if len(argv) > 2 else 2
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_DOMAIN_ID=os.environ.get("ROS_DOMAIN_ID", "197"))
    for _ in range(rounds):
        for graph in GRAPHS:
            res = subprocess.run([sys.executable, "-m", "bench.inprocess", "--graph", graph,
                                  str(iterations)], env=env, capture_output=True, text=True,
                                 timeout=600)
            line = next((s for s in res.stdout.splitlines() if s.startswith("INPROCESS")), None)
            if line is None:
                print(f"bench.inprocess: the {graph} graph failed (exit {res.returncode}): "
                      f"{res.stderr[-2000:]}", file=sys.stderr)
                return 1
            print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
