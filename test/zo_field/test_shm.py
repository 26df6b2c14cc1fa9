"""Zombie Fast DDS shared-memory ports: which ones are found and removed, which are kept."""

from __future__ import annotations

import fcntl
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from zo_field.launch import shm


def _port(d: Path, port: int, lock: str | None = "_el", age: float = 3600.0) -> list[Path]:
    """The files Fast DDS makes for one port (segment, lock file, semaphore), ``age`` s old."""
    names = [f"fastrtps_port{port}", f"sem.fastrtps_port{port}_mutex"]
    if lock:
        names.append(f"fastrtps_port{port}{lock}")
    files = [d / n for n in names]
    t = time.time() - age
    for f in files:
        f.write_bytes(b"\0" * 64)
        os.utime(f, (t, t))
    return files


def test_domain_ports_follow_the_rtps_port_formula() -> None:
    assert shm.domain_ports(0) == range(7400, 7650)
    assert shm.domain_ports(180)[11] == 52411  # user unicast port of participant 0
    with pytest.raises(ValueError, match="-1"):
        shm.domain_ports(-1)


def test_an_unlocked_or_lockless_port_is_a_zombie_and_every_file_of_it_goes(tmp_path: Path
                                                                            ) -> None:
    unlocked = _port(tmp_path, 52411)
    lockless = _port(tmp_path, 52413, lock=None)  # what killed runs left on domain 180
    shared = _port(tmp_path, 7003, lock="_sl")
    assert shm.zombie_ports([shm.domain_ports(180), shm.HOST_PORTS], tmp_path) == [
        7003, 52411, 52413]
    assert shm.clean([shm.domain_ports(180), shm.HOST_PORTS], tmp_path) == [7003, 52411, 52413]
    assert not any(f.exists() for f in unlocked + lockless + shared)
    assert list(tmp_path.iterdir()) == []


def test_a_held_port_a_young_port_and_other_domains_are_kept(tmp_path: Path) -> None:
    held = _port(tmp_path, 52415)
    young = _port(tmp_path, 52417, age=0.0)  # maybe being created: its lock may come
    other = _port(tmp_path, 52661)  # domain 181
    segment = tmp_path / "fastrtps_0123456789abcdef"  # not a port: never touched
    segment.write_bytes(b"x")
    with open(held[-1], "rb") as f:  # a live listener holds its exclusive lock
        fcntl.flock(f, fcntl.LOCK_EX)
        assert shm.clean([shm.domain_ports(180)], tmp_path) == []
    assert all(p.exists() for p in [*held, *young, *other, segment])
    # Once the holder is gone (the kernel drops its flock), the port is a zombie.
    assert shm.clean([shm.domain_ports(180)], tmp_path, now=time.time()) == [52415]
    assert shm.clean([shm.domain_ports(180)], tmp_path, now=time.time() + 10.0) == [52417]
    assert all(p.exists() for p in [*other, segment])


def test_a_missing_directory_has_no_zombies(tmp_path: Path) -> None:
    assert shm.clean([shm.domain_ports(1)], tmp_path / "absent") == []
    assert shm.zombie_segments(tmp_path / "absent") == []


def _segment(d: Path, name: str, lock: bool = True, age: float = 3600.0,
             size: int = 1000) -> list[Path]:
    """A participant's segment and (with ``lock``) its lock file, ``age`` s old."""
    files = [d / name] + ([d / f"{name}_el"] if lock else [])
    t = time.time() - age
    for f, n in zip(files, (size, 0), strict=False):
        f.write_bytes(b"\0" * n)
        os.utime(f, (t, t))
    return files


def test_segments_no_live_process_holds_are_zombies_and_go_with_their_lock_files(
        tmp_path: Path) -> None:
    """A killed participant's segment: its lock file held by nobody, or gone. A held one, a
    young one (its owner may not have locked it yet), a port and other names are kept."""
    unlocked = _segment(tmp_path, "fastrtps_00000000000000a1", size=3000)
    lockless = _segment(tmp_path, "fastrtps_00000000000000a2", lock=False, size=500)
    held = _segment(tmp_path, "fastrtps_00000000000000a3")
    young = _segment(tmp_path, "fastrtps_00000000000000a4", age=0.0)
    port = _port(tmp_path, 52411, age=3600.0)
    other = _segment(tmp_path, "fastrtps_0000000000000xyz")  # not 16 hex digits
    with open(held[1], "rb") as f:  # its live participant holds the lock
        fcntl.flock(f, fcntl.LOCK_EX)
        assert shm.zombie_segments(tmp_path) == [
            "fastrtps_00000000000000a1", "fastrtps_00000000000000a2"]
        assert shm.clean_segments(tmp_path) == (2, 3500)
    assert not any(p.exists() for p in unlocked + lockless)
    assert all(p.exists() for p in [*held, *young, *port, *other])
    # Once its holder is gone, and once the young one is old enough, they go too.
    assert shm.clean_segments(tmp_path, now=time.time() + 10.0) == (2, 2000)
    assert all(p.exists() for p in [*port, *other])


def test_clean_all_removes_the_zombie_ports_of_the_ranges_and_every_zombie_segment(
        tmp_path: Path) -> None:
    """The launcher's one call before and after its run."""
    ports = _port(tmp_path, 52411, lock=None) + _port(tmp_path, 7003, lock="_sl")
    elsewhere = _port(tmp_path, 9000, lock=None)  # not in the ranges asked for
    segment = _segment(tmp_path, "fastrtps_00000000000000b1", size=700)
    done = shm.clean_all([shm.domain_ports(180), shm.HOST_PORTS], tmp_path)
    assert done == shm.Cleaned(ports=[7003, 52411], segments=1, freed=700) and done
    assert not any(p.exists() for p in ports + segment)
    assert all(p.exists() for p in elsewhere)
    assert not shm.clean_all([shm.domain_ports(180)], tmp_path)  # nothing left: falsy


def test_a_live_participant_owns_its_segment_and_a_killed_ones_is_a_zombie() -> None:
    """A real Fast DDS participant (rclpy) in its own process: while it lives its segment
    is not a zombie; SIGKILLed, it leaves the segment behind, which clean_segments removes."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID="231")
    code = ("import rclpy, sys\nrclpy.init()\nnode = rclpy.create_node('segment_owner')\n"
            "print('up', flush=True)\nsys.stdin.readline()\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, env=env, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline() == "up\n"
        owned = shm.own_segments(proc.pid)
        assert len(owned) == 1, owned
        files = [shm.SHM_DIR / owned[0], shm.SHM_DIR / f"{owned[0]}_el"]
        assert all(p.exists() for p in files)
        assert owned[0] not in shm.zombie_segments(min_age=0.0)
    finally:
        proc.kill()
        proc.wait(timeout=10)
    assert all(p.exists() for p in files)  # nobody removes a killed owner's segment
    assert owned[0] in shm.zombie_segments(min_age=0.0)
    count, freed = shm.clean_segments(min_age=0.0)
    assert count >= 1 and freed > 0
    assert not any(p.exists() for p in files)


_LISTENER = """
import fcntl, sys, time
locked = [open(p, "rb") for p in sys.stdin.readline().split()]
opened = [open(p, "rb") for p in sys.stdin.readline().split()]
for f in locked:
    fcntl.flock(f, fcntl.LOCK_EX if f.name.endswith("_el") else fcntl.LOCK_SH)
print("held", flush=True)
time.sleep(60)
"""


def test_the_ports_a_process_listens_on_are_those_whose_lock_files_it_holds_locked(
        tmp_path: Path) -> None:
    """A real child process, as a Fast DDS participant: it holds the exclusive lock of one
    port's lock file and the shared lock of another's. A lock file it only has open (as
    when it tests another's port for a zombie) and a segment it maps are not its ports."""
    child = subprocess.Popen([sys.executable, "-c", _LISTENER], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None and child.stdin is not None
        locked = [_port(tmp_path, 7003)[-1], _port(tmp_path, 52411, lock="_sl")[-1]]
        opened = [_port(tmp_path, 52413)[-1], _port(tmp_path, 52415, lock=None)[0]]
        child.stdin.write(" ".join(map(str, locked)) + "\n" + " ".join(map(str, opened)) + "\n")
        child.stdin.flush()
        assert child.stdout.readline() == "held\n"
        assert shm.lock_ports(child.pid) == [7003, 52411]
        assert shm.participant_ports(child.pid) == ([7003, 52411], [])  # it binds no UDP
        assert shm.lock_ports(os.getpid()) == []  # it holds no lock of these
    finally:
        child.kill()
        child.wait()
    assert shm.lock_ports(child.pid) == []  # gone: nothing to read


def test_held_ports_keep_their_number_from_a_listener_then_every_file_goes(
        tmp_path: Path) -> None:
    """A dead listener's port (lock file unlocked), one that has lost its lock files, and a
    live listener's: the first two are held, so a listener testing them as Fast DDS does
    (an exclusive or shared ``flock``, not waiting) cannot take them, and then removed;
    the live one is left as it is."""
    dead = _port(tmp_path, 7004)
    lockless = _port(tmp_path, 52417, lock=None)
    live = _port(tmp_path, 52419)
    with open(live[-1], "rb") as owner:
        fcntl.flock(owner, fcntl.LOCK_EX)
        with shm.held([7004, 52417, 52419, 52421], tmp_path) as ports:
            assert ports == [7004, 52417, 52421]  # 52421: no files, held all the same
            for port in ports:
                for suffix, mode in (("_el", fcntl.LOCK_EX), ("_sl", fcntl.LOCK_SH)):
                    with open(tmp_path / f"fastrtps_port{port}{suffix}", "rb") as f, \
                            pytest.raises(BlockingIOError):
                        fcntl.flock(f, mode | fcntl.LOCK_NB)
        assert not any(p.exists() for p in dead + lockless)
        assert not any(tmp_path.glob("fastrtps_port52421*"))
        assert all(p.exists() for p in live)


def test_release_unlinks_only_the_lock_files_and_remove_every_file(tmp_path: Path) -> None:
    first = _port(tmp_path, 7020)
    second = _port(tmp_path, 7022, lock="_sl")
    other = _port(tmp_path, 7024)
    shm.release([7020, 7022], tmp_path)
    assert [p.exists() for p in first] == [True, True, False]  # segment, semaphore, lock
    assert [p.exists() for p in second] == [True, True, False]
    shm.remove([7020, 7022, 7026], tmp_path)  # 7026 has no files: nothing to do
    assert not any(p.exists() for p in first + second)
    assert all(p.exists() for p in other)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _can_bind(port: int, host: str) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
        return True


def test_reserved_ports_cannot_be_bound_until_the_block_ends() -> None:
    mine, theirs = _free_udp_port(), _free_udp_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
        other.bind(("127.0.0.1", theirs))  # bound by someone else: skipped, still theirs
        with shm.reserved([mine, theirs]) as held:
            assert held == [mine]
            # A participant binds its unicast ports on every address (0.0.0.0).
            assert not _can_bind(mine, "0.0.0.0") and not _can_bind(mine, "127.0.0.1")
        assert _can_bind(mine, "0.0.0.0")
        assert not _can_bind(theirs, "127.0.0.1")


def _bound(sock: socket.socket, port: int) -> bool:
    try:
        sock.bind(("127.0.0.1", port))
    except OSError:
        return False
    return True


def test_bound_ports_are_a_process_s_own_udp_ports_without_the_shared_multicast_ones() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as b:
        a.bind(("127.0.0.1", 0))  # no gap between finding a free port and binding it
        unicast = a.getsockname()[1]
        # Offset 1 of a domain's ports: its user multicast port, which every participant
        # shares.
        multicast = next(p for d in range(200, 233)
                         if _bound(b, p := shm.PORT_BASE + shm.DOMAIN_GAIN * d + 1))
        ports = shm.bound_ports(os.getpid())
    assert unicast in ports and multicast not in ports, (unicast, multicast, ports)
    assert shm.bound_ports(2**22 + 7) == []  # no such process
