"""The project's Fast DDS profiles over real DDS, with a reader that was not running while a
burst came.

A subscriber process is stopped (SIGSTOP) while a publisher process writes a burst,
reliable, to it, then continued.

* Its shared-memory port must hold every message of 1500 meanwhile: a full port drops what
  is pushed into it, and the writer (history depth 100) can repair at most its last 100.
  With the profile (``zo_msgs_py/fastdds_profiles.xml``, a 4096-message port) all 1500
  arrive; without it, as a control that this burst does overflow the default port, fewer do.
* A burst larger than the port (or, over UDP, the socket's buffer) loses its middle, and
  the writer then sends nothing more, as a lockstep writer does until its iteration ends.
  The writer's last 100 must come soon after the reader has taken what its port held: the
  reader learns of them only from the writer's periodic heartbeat, 3 s by default and 0.5 s
  in the profiles, which is less than an agent's 2 s neighbour timeout.

A transient local writer that sends a sample every 20 ms to three reader processes (the
lockstep's inputs with catch-up) must not draw an ACKNACK from each reader for each sample:
the profiles turn off the heartbeat Fast DDS adds to every sample of a full history.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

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
        top = [-1]
        def take(m):
            got.add(m.data)
            top[0] = max(top[0], m.data)
        node.create_subscription(UInt32, topic, take, qos)
        print("subscribed", flush=True)
        end = time.monotonic() + 60
        last = -1
        while time.monotonic() < end and not stop:
            rclpy.spin_once(node, timeout_sec=0.05)
            if len(got) != last:
                last = len(got)
                print("got", last, top[0], flush=True)
finally:
    node.destroy_node()
    rclpy.try_shutdown()
"""


def _burst(env: dict[str, str], burst: int = BURST, seconds: float = 2.0
           ) -> list[tuple[float, int, int]]:
    """What the stopped-then-continued reader took of a burst of ``burst`` messages in the
    ``seconds`` after it went on: (seconds since it went on, messages so far, the highest
    message's number) each time the count grew."""
    argv = [sys.executable, "-c", _ROLE]
    sub = subprocess.Popen([*argv, "sub", str(burst), str(2 * burst), TOPIC], env=env,
                           stdout=subprocess.PIPE, text=True)
    pub = subprocess.Popen([*argv, "pub", str(burst), str(WRITER_DEPTH), TOPIC], env=env,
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
        t0 = time.monotonic()
        taken: list[tuple[float, int, int]] = []
        end, partial = t0 + seconds, ""
        os.set_blocking(sub.stdout.fileno(), False)
        while time.monotonic() < end and not (taken and taken[-1][1] == burst):
            # A non-blocking read can return part of a line: parse whole lines only.
            line = partial + sub.stdout.readline()
            if line and not line.endswith("\n"):
                partial = line
                time.sleep(0.005)
                continue
            partial = ""
            if line.startswith("got"):
                _, count, top = line.split()
                taken.append((time.monotonic() - t0, int(count), int(top)))
            elif not line:
                time.sleep(0.005)
        return taken
    finally:
        pub.stdin.close()  # the writer ends on it
        _end([sub, pub])


def _end(procs: list[subprocess.Popen[str]]) -> None:
    """Stop the role processes (SIGINT, after SIGCONT should one be stopped) and wait for
    them, killing any that does not end within 10 s."""
    for p in procs:
        if p.poll() is None:
            os.kill(p.pid, signal.SIGCONT)
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=10)


def _count(taken: list[tuple[float, int, int]]) -> int:
    return taken[-1][1] if taken else 0


def _base(domain: int) -> dict[str, str]:
    base = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                PYTHONUNBUFFERED="1")
    base.pop(environment.FASTDDS_PROFILES_VAR, None)
    return base


def test_a_burst_beyond_the_default_port_reaches_a_stopped_reader(domain: int) -> None:
    base = _base(domain)
    with_profile, note = environment.fastdds_profile(base)
    assert note is None
    assert with_profile[environment.FASTDDS_PROFILES_VAR] == str(environment.FASTDDS_PROFILES)
    assert _count(_burst(with_profile)) == BURST
    # The control: Fast DDS's own port drops most of the same burst.
    assert _count(_burst(base)) <= 512 + WRITER_DEPTH


#: A burst past the project's shared-memory port (4096 messages) and past the UDP
#: profile's 4 MiB socket buffer (about 5000 of these datagrams), for each transport.
LOSSY_BURST = {"shm": 6000, "udp": 12000}
#: The longest the writer's last messages may come after the reader has taken the rest:
#: the profiles' heartbeat period (0.5 s) and time to answer it. Measured (2026-12-23):
#: 0.02 s in 8 of 8 with the profiles (a heartbeat came while the reader was still taking
#: its port's 0.7-1.0 s of messages), 1.20-2.17 s in 7 of 7 with Fast DDS's 3 s.
REPAIR_WITHIN = 1.0


@pytest.mark.parametrize("transport", sorted(LOSSY_BURST))
def test_a_burst_that_loses_messages_has_its_tail_repaired_soon(domain: int,
                                                               transport: str) -> None:
    env, note = environment.fastdds_profile(_base(domain), transport)
    assert note is None
    burst = LOSSY_BURST[transport]
    taken = _burst(env, burst, seconds=6.0)
    assert taken, "the reader took nothing of the burst"
    last = burst - 1
    assert taken[-1][2] == last, (
        f"the writer's last message ({last}) never came in 6 s: took {taken[-3:]}")
    assert _count(taken) < burst, f"no message of {burst} was lost over {transport}: no test"
    # The reader takes in order: what its port held, then (after a heartbeat) the tail.
    before = [t for t, _, top in taken if top < burst - WRITER_DEPTH]
    tail = next(t for t, _, top in taken if top == last)
    held = before[-1] if before else 0.0
    assert tail - held <= REPAIR_WITHIN, (
        f"over {transport} the writer's last {WRITER_DEPTH} messages came {tail - held:.2f} s "
        f"after the reader had taken what its port held (at {held:.2f} s), more than "
        f"{REPAIR_WITHIN} s: is the profiles' heartbeatPeriod still 0.5 s?")


#: A writer of the lockstep's inputs in a run with catch-up: reliable, transient local,
#: keep last 64 (``zo_msgs_py.qos.LOCKSTEP_INPUTS``), paced as a slow lockstep.
_PACED = r"""
import sys, time
from pathlib import Path
import rclpy
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import UInt32
samples, readers, topic, threads = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4]

def receive_wakeups():
    # Voluntary context switches of Fast DDS's receive threads (dds.udp.PORT over UDP,
    # dds.shm.PORT over shared memory): one per message that found the thread waiting,
    # such as a reader's ACKNACK.
    total = 0
    for task in Path("/proc/self/task").iterdir():
        try:
            if (task / "comm").read_text().startswith(threads):
                status = (task / "status").read_text().splitlines()
                total += int(next(x for x in status if x.startswith("voluntary_ctxt")).split()[1])
        except (OSError, StopIteration):
            pass  # a thread that ended meanwhile
    return total

rclpy.init()
node = rclpy.create_node("paced_pub")
qos = QoSProfile(depth=64, history=HistoryPolicy.KEEP_LAST,
                 reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
pub = node.create_publisher(UInt32, topic, qos)
try:
    deadline = time.monotonic() + 30
    while pub.get_subscription_count() < readers and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)  # the discovery traffic's tail
    before = receive_wakeups()
    for i in range(samples):
        pub.publish(UInt32(data=i))
        time.sleep(0.02)
    time.sleep(0.1)
    print("matched", pub.get_subscription_count(), "wakeups", receive_wakeups() - before,
          flush=True)
finally:
    node.destroy_node()
    rclpy.try_shutdown()
"""

PACED_SAMPLES, PACED_READERS = 150, 3


#: The receive threads of each transport, by the name Fast DDS gives them.
RECEIVE_THREADS = {"udp": "dds.udp.", "shm": "dds.shm."}


def _paced(env: dict[str, str], transport: str) -> int:
    """How often the receive threads of a writer process (:data:`_PACED`) woke while it
    sent :data:`PACED_SAMPLES` samples 20 ms apart to :data:`PACED_READERS` reader
    processes over ``transport``."""
    argv = [sys.executable, "-c", _ROLE, "sub", str(PACED_SAMPLES), "64", "/paced_test"]
    subs = [subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, text=True)
            for _ in range(PACED_READERS)]
    try:
        for sub in subs:
            assert sub.stdout is not None and sub.stdout.readline().strip() == "subscribed"
        out = subprocess.run([sys.executable, "-c", _PACED, str(PACED_SAMPLES),
                              str(PACED_READERS), "/paced_test", RECEIVE_THREADS[transport]],
                             env=env, text=True,
                             capture_output=True, timeout=90).stdout.split()
        assert out[:2] == ["matched", str(PACED_READERS)], out
        return int(out[3])
    finally:
        _end(subs)


@pytest.mark.parametrize("transport", sorted(RECEIVE_THREADS))
def test_a_transient_local_writer_draws_no_acknack_per_sample(
        domain: int, tmp_path, transport: str) -> None:
    """Fast DDS 2.14 adds a heartbeat to each sample of a writer whose history is full, as a
    transient local one's stays, and each reader answers each heartbeat with an ACKNACK:
    in 61 agents as 63 processes, one datagram back per delivery (fastdds_udp.xml). Both
    profiles turn the piggyback off; the control, the same profile with it on, shows
    that this writer does draw those answers. Measured (2026-12-23): over UDP 21 and 27
    wake-ups with the profile, 290 and 321 in the control; over shared memory 27 and 28,
    228 and 230."""
    env, note = environment.fastdds_profile(_base(domain), transport)
    assert note is None
    quiet = _paced(env, transport)
    control = tmp_path / "piggyback.xml"
    text = Path(env[environment.FASTDDS_PROFILES_VAR]).read_text()
    element = "<disable_heartbeat_piggyback>true</disable_heartbeat_piggyback>"
    assert element in text
    control.write_text(text.replace(element, ""))
    noisy = _paced({**env, environment.FASTDDS_PROFILES_VAR: str(control)}, transport)
    # With piggybacks about one ACKNACK per sample and reader after the 64th sample.
    assert noisy >= PACED_READERS * (PACED_SAMPLES - 64) // 2, (quiet, noisy)
    assert quiet <= noisy // 4, (quiet, noisy)
