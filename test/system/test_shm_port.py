"""The project's Fast DDS profile over real DDS: a burst larger than Fast DDS's default
shared-memory port (512 messages) reaches a reader that was not running while it came.

A subscriber process is stopped (SIGSTOP) while a publisher process writes 1500 messages,
reliable, to it, then continued. Its port must hold every message meanwhile: a full port
drops what is pushed into it, and the writer (history depth 100) can repair at most its
last 100. With the profile (``zo_msgs_py/fastdds_profiles.xml``, a 4096-message port) all
1500 arrive; without it, as a control that this burst does overflow the default port,
fewer do.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from zo_msgs_py import environment

BURST = 1500
WRITER_DEPTH = 100
TOPIC = "/shm_port_test"

_ROLE = r"""
import signal, sys, time
import rclpy
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import UInt32
role, burst, depth, topic = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
stop = []
signal.signal(signal.SIGINT, lambda *_: stop.append(True))  # ends the loop, not a callback
rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
node = rclpy.create_node(f"shm_port_{role}")
qos = QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST,
                 reliability=ReliabilityPolicy.RELIABLE)
try:
    if role == "pub":
        pub = node.create_publisher(UInt32, topic, qos)
        deadline = time.monotonic() + 30
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        print("matched", pub.get_subscription_count(), flush=True)
        sys.stdin.readline()  # the reader is stopped now
        for i in range(burst):
            pub.publish(UInt32(data=i))
        print("sent", flush=True)
        sys.stdin.readline()  # the test has counted (or closed stdin)
    else:
        got = set()
        node.create_subscription(UInt32, topic, lambda m: got.add(m.data), qos)
        print("subscribed", flush=True)
        end = time.monotonic() + 60
        last = -1
        while time.monotonic() < end and not stop:
            rclpy.spin_once(node, timeout_sec=0.05)
            if len(got) != last:
                last = len(got)
                print("got", last, flush=True)
finally:
    node.destroy_node()
    rclpy.try_shutdown()
"""


def _burst(env: dict[str, str]) -> int:
    """Messages of the burst the stopped-then-continued reader has 2 s after it goes on."""
    argv = [sys.executable, "-c", _ROLE]
    sub = subprocess.Popen([*argv, "sub", str(BURST), str(2 * BURST), TOPIC], env=env,
                           stdout=subprocess.PIPE, text=True)
    pub = subprocess.Popen([*argv, "pub", str(BURST), str(WRITER_DEPTH), TOPIC], env=env,
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert sub.stdout is not None and pub.stdout is not None and pub.stdin is not None
    try:
        assert sub.stdout.readline().strip() == "subscribed"
        assert pub.stdout.readline().split()[:2] == ["matched", "1"], "no match in 30 s"
        time.sleep(0.5)  # let the reader take any discovery traffic before it stops
        os.kill(sub.pid, signal.SIGSTOP)
        pub.stdin.write("go\n")
        pub.stdin.flush()
        assert pub.stdout.readline().strip() == "sent"
        os.kill(sub.pid, signal.SIGCONT)
        got, end, partial = 0, time.monotonic() + 2.0, ""
        os.set_blocking(sub.stdout.fileno(), False)
        while time.monotonic() < end and got < BURST:
            # A non-blocking read can return part of a line: parse whole lines only.
            line = partial + sub.stdout.readline()
            if line and not line.endswith("\n"):
                partial = line
                time.sleep(0.02)
                continue
            partial = ""
            if line.startswith("got"):
                got = int(line.split()[1])
            elif not line:
                time.sleep(0.02)
        return got
    finally:
        if sub.poll() is None:
            os.kill(sub.pid, signal.SIGCONT)
            sub.send_signal(signal.SIGINT)
        pub.stdin.close()
        for p in (pub, sub):
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=10)


def test_a_burst_beyond_the_default_port_reaches_a_stopped_reader(domain: int) -> None:
    base = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                PYTHONUNBUFFERED="1")
    base.pop(environment.FASTDDS_PROFILES_VAR, None)
    with_profile, note = environment.fastdds_profile(base)
    assert note is None
    assert with_profile[environment.FASTDDS_PROFILES_VAR] == str(environment.FASTDDS_PROFILES)
    assert _burst(with_profile) == BURST
    # The control: Fast DDS's own port drops most of the same burst.
    assert _burst(base) <= 512 + WRITER_DEPTH
