"""The inputs' QoS over real DDS: a transient-local reader (an agent with ``--catch-up``)
gets what was published before it existed; a volatile one (every other agent, ``ros2 topic
echo``) does not, and a volatile publisher (``ros2 topic pub``) still reaches only it."""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import rclpy
from geometry_msgs.msg import PointStamped
from rclpy.executors import SingleThreadedExecutor

from zo_msgs_py import convert, qos

DT_NS = 100_000_000


def test_only_a_transient_local_reader_gets_the_inputs_sent_before_it() -> None:
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=222 - os.getpid() % 10)
    node = rclpy.create_node("qos_history", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)

    def spin_until(done: Callable[[], bool]) -> None:
        deadline = time.monotonic() + 10
        while not done() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)

    try:
        pub = node.create_publisher(PointStamped, "/agent_0/pose", qos.LOCKSTEP_INPUTS.profile)
        pub.publish(convert.encode_point([1.0, 2.0], 0, DT_NS))
        got: dict[str, list[int]] = {"catch_up": [], "volatile": []}
        for name, profile in (("catch_up", qos.LOCKSTEP_INPUTS), ("volatile", qos.LOCKSTEP)):
            node.create_subscription(
                PointStamped, "/agent_0/pose",
                lambda raw, name=name: got[name].append(convert.decode_point(raw, 2, DT_NS)[0]),
                profile.profile, raw=True)
        spin_until(lambda: bool(got["catch_up"]) and pub.get_subscription_count() == 2)
        assert got == {"catch_up": [0], "volatile": []}
        plain = node.create_publisher(PointStamped, "/agent_0/pose", qos.LOCKSTEP.profile)
        spin_until(lambda: plain.get_subscription_count() >= 1)
        # Matching within one participant is done when the endpoint is created.
        assert plain.get_subscription_count() == 1  # the volatile reader only
        plain.publish(convert.encode_point([1.0, 2.0], 1, DT_NS))
        spin_until(lambda: bool(got["volatile"]))
        assert got == {"catch_up": [0], "volatile": [1]}
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
