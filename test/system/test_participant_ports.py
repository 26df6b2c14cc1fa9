"""The project's Fast DDS profiles over real DDS: a participant finds ports past the first
101 participants of its domain on this host.

Every process's first participant has id 0, and Fast DDS binds the ports of the next id
while one is taken, up to ``mutation_tries`` times (100 by default,
``RTPSParticipantImpl::createReceiverResources``). So on one host the 102nd process of a
domain got no unicast port at all and was never discovered: a run of 127 agents as 129
processes matched only 99 agents, whatever the deadline (docs/benchmarks.md of
2026-12-21). The test holds the unicast ports of participant ids 0 to 100 of its domain, as
101 running processes would, and starts a talker and a listener, each a client of a
discovery server (as the nodes of a large run are). With the project's profile the
listener hears the talker; as a control, the same profile without ``mutation_tries`` does
not.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from zo_field.launch import discovery, shm
from zo_msgs_py import environment

#: Participant ids whose ports the test holds: Fast DDS's default mutation_tries moves a
#: participant at most this far.
HELD = 101
#: Seconds the control waits for a listener that must stay deaf.
CONTROL_WAIT = 8.0

_ROLE = r"""
import sys, time
import rclpy
from std_msgs.msg import UInt32
role, wait = sys.argv[1], float(sys.argv[2])
rclpy.init()
node = rclpy.create_node(f"ports_{role}")
try:
    if role == "pub":
        pub = node.create_publisher(UInt32, "/ports_test", 10)
        end = time.monotonic() + wait
        while time.monotonic() < end:
            pub.publish(UInt32(data=7))
            time.sleep(0.05)
    else:
        got = []
        node.create_subscription(UInt32, "/ports_test", lambda m: got.append(m.data), 10)
        end = time.monotonic() + wait
        while time.monotonic() < end and not got:
            rclpy.spin_once(node, timeout_sec=0.05)
        print("heard" if got else "deaf", flush=True)
finally:
    node.destroy_node()
    rclpy.try_shutdown()
"""


def participant_ports(domain: int, ids: range) -> list[int]:
    """The metatraffic and user-data unicast ports of participant ``ids`` in ``domain``
    (the RTPS well-known ports: 7400 + 250 domain + 10 or 11, + 2 per participant id)."""
    base = 7400 + 250 * domain
    return [base + offset + 2 * i for i in ids for offset in (10, 11)]


def _heard(env: dict[str, str], wait: float) -> bool:
    argv = [sys.executable, "-c", _ROLE]
    sub = subprocess.Popen([*argv, "sub", str(wait)], env=env, stdout=subprocess.PIPE,
                           text=True)
    pub = subprocess.Popen([*argv, "pub", str(wait + 5.0)], env=env,
                           stdout=subprocess.DEVNULL)
    try:
        out, _ = sub.communicate(timeout=wait + 30.0)
        return out.strip() == "heard"
    finally:
        for p in (sub, pub):
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)


def _without_mutation_tries(profile: Path, out: Path) -> Path:
    text = profile.read_text()
    stripped = re.sub(r"\s*<builtin>\s*<mutation_tries>\d+</mutation_tries>\s*</builtin>",
                      "", text)
    assert stripped != text, f"{profile} sets no mutation_tries"
    out.write_text(stripped)
    return out


@pytest.mark.parametrize("transport", sorted(environment.TRANSPORT_PROFILES))
def test_a_participant_past_the_first_101_of_its_domain_is_heard(
        domain: int, tmp_path: Path, transport: str) -> None:
    base = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                PYTHONUNBUFFERED="1")
    base.pop(environment.FASTDDS_PROFILES_VAR, None)
    env, note = environment.fastdds_profile(base, transport)
    assert note is None
    server = discovery.DiscoveryServer(tmp_path / "server.log")
    try:
        env = discovery.client_env(env, server.address)
        ports = participant_ports(domain, range(HELD))
        # A port some other process has bound meanwhile (a socket's ephemeral port: the
        # test's domains lie in that range) is as taken as one held here.
        with shm.reserved(ports):
            assert _heard(env, 20.0)
            control = dict(env)
            control[environment.FASTDDS_PROFILES_VAR] = str(_without_mutation_tries(
                environment.TRANSPORT_PROFILES[transport], tmp_path / "control.xml"))
            assert not _heard(control, CONTROL_WAIT)
    finally:
        server.stop()
