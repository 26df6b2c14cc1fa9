"""Zombie Fast DDS shared-memory ports, and the launcher's clean-up of those its run uses.

Fast DDS's shared-memory (SHM) transport gives every participant's listening port a file
``/dev/shm/fastrtps_port<P>``, a lock file ``…_el`` (or ``…_sl``) that the listening
process holds with ``flock`` while it lives, and a named semaphore
``/dev/shm/sem.fastrtps_port<P>_mutex``. A process that ends cleanly removes them. One
killed (SIGKILL, OOM, a crash) leaves them behind, and a later participant that gets the
same port number opens the old file again. Measured here (2026-12-15): domain 180 of this
machine held eight such files from killed test runs, and every run on it had one node that
matched all its peers and then received nothing at all, for the whole run (3 of 3 runs;
0 of 2 once the files were gone). Nothing in DDS reports it; the hub only sees an agent that
never answers. The wheels' ``fastdds shm clean`` does not help: it only looks at ports that
still have a lock file, and these had none.

So before its nodes start, the launcher removes the zombie ports its run can meet
(:func:`clean`): a port is a zombie when no process holds its lock file (or the lock file
is gone), and every file of it is older than :data:`MIN_AGE` (a port being created right
now, whose lock is not yet taken, is left alone). It looks only at the port numbers of its
own domain, whose id it holds (:class:`zo_field.launch.launcher.DomainLock`), and at the
host-wide range below the first domain's (:data:`HOST_PORTS`), where each participant of
the LOCALHOST discovery range also listens (observed: UDP and SHM port 7000 + its index).
The test suite does the same for the domains its tests use, once per session
(``test/conftest.py``).

Pure standard library.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import socket
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

#: Where Fast DDS keeps its SHM files on Linux.
SHM_DIR = Path("/dev/shm")
#: RTPS port numbers (RTPS 2.2 §9.6.1.1 as Fast DDS sets them): domain d owns
#: PORT_BASE + DOMAIN_GAIN·d … + DOMAIN_GAIN − 1.
PORT_BASE = 7400
DOMAIN_GAIN = 250
#: Ports below the first domain's that participants of the LOCALHOST range listen on too.
HOST_PORTS = range(7000, PORT_BASE)
#: Seconds since every file of a port last changed before it may be taken for a zombie:
#: longer than a listener takes from creating its port to locking it (well under 1 ms).
MIN_AGE = 2.0

_PORT_FILE = re.compile(r"fastrtps_port(\d+)")
_LOCKS = ("_el", "_sl")


def domain_ports(domain: int) -> range:
    """The port numbers of ROS_DOMAIN_ID ``domain``."""
    if domain < 0:
        raise ValueError(f"domain id must be ≥ 0, got {domain}")
    base = PORT_BASE + DOMAIN_GAIN * domain
    return range(base, base + DOMAIN_GAIN)


def port_files(shm_dir: Path, port: int) -> list[Path]:
    """Every file of SHM port ``port`` that exists: segment, lock files, semaphore."""
    names = [f"fastrtps_port{port}", *(f"fastrtps_port{port}{s}" for s in _LOCKS),
             f"sem.fastrtps_port{port}_mutex"]
    return [p for p in (shm_dir / n for n in names) if p.exists()]


def _locked(path: Path) -> bool:
    """Whether a live process holds ``path``'s flock (as ``fastdds shm clean`` tests it)."""
    try:
        with open(path, "rb") as f:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except FileNotFoundError:
        return False
    except OSError:
        return True
    return False


def zombie_ports(ranges: Iterable[range], shm_dir: Path = SHM_DIR, min_age: float = MIN_AGE,
                 now: float | None = None) -> list[int]:
    """The ports of ``ranges`` that have a segment file, no held lock and no file younger
    than ``min_age`` seconds, in increasing order."""
    now = time.time() if now is None else now
    wanted = [r for r in ranges if len(r)]
    try:
        names = os.listdir(shm_dir)
    except FileNotFoundError:
        return []
    out = []
    for name in names:
        m = _PORT_FILE.fullmatch(name)
        if m is None or not any(int(m.group(1)) in r for r in wanted):
            continue
        port = int(m.group(1))
        files = port_files(shm_dir, port)
        try:
            young = any(now - p.stat().st_mtime < min_age for p in files)
        except FileNotFoundError:  # its owner removed it meanwhile: not a zombie
            continue
        if young or any(_locked(shm_dir / f"{name}{s}") for s in _LOCKS):
            continue
        out.append(port)
    return sorted(out)


def clean(ranges: Iterable[range], shm_dir: Path = SHM_DIR, min_age: float = MIN_AGE,
          now: float | None = None) -> list[int]:
    """Remove every file of the zombie ports of ``ranges``; returns those ports."""
    ports = zombie_ports(ranges, shm_dir, min_age, now)
    remove(ports, shm_dir)
    return ports


def listening_ports(pid: int, proc: Path = Path("/proc")) -> list[int]:
    """The SHM ports process ``pid`` listens on: those whose lock file it holds open and
    whose number it has bound as a UDP port too (a participant listens on both with the
    same numbers), so never another process's port that it only happens to be testing."""
    locks, sockets = _open_ports(pid, proc)
    return sorted(locks & udp_ports(sockets, proc))


def bound_ports(pid: int, proc: Path = Path("/proc")) -> list[int]:
    """The UDP ports process ``pid`` has bound that are its participant's alone: all but
    the ports every participant of a domain shares, its multicast ports (offsets 0 and 1
    of the domain's 250)."""
    _, sockets = _open_ports(pid, proc)
    return sorted(p for p in udp_ports(sockets, proc)
                  if p < PORT_BASE or (p - PORT_BASE) % DOMAIN_GAIN > 1)


def _open_ports(pid: int, proc: Path) -> tuple[set[int], set[int]]:
    """(SHM ports whose lock file process ``pid`` holds open, inodes of its sockets)."""
    locks: set[int] = set()
    sockets: set[int] = set()
    try:
        fds = list((proc / str(pid) / "fd").iterdir())
    except OSError:  # gone, or not ours to read
        return locks, sockets
    for fd in fds:
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        m = _LOCK_TARGET.fullmatch(target)
        if m is not None:
            locks.add(int(m.group(1)))
        m = _SOCKET.fullmatch(target)
        if m is not None:
            sockets.add(int(m.group(1)))
    return locks, sockets


_LOCK_TARGET = re.compile(r".*/fastrtps_port(\d+)(?:_el|_sl)")
_SOCKET = re.compile(r"socket:\[(\d+)\]")


def udp_ports(inodes: set[int], proc: Path = Path("/proc")) -> set[int]:
    """The local port numbers of the IPv4 UDP sockets among ``inodes``
    (``/proc/net/udp``: local address as hex ``ADDR:PORT``, the inode in column 10)."""
    out: set[int] = set()
    try:
        lines = (proc / "net" / "udp").read_text().splitlines()[1:]
    except OSError:
        return out
    for line in lines:
        f = line.split()
        if len(f) > 9 and int(f[9]) in inodes:
            out.add(int(f[1].rsplit(":", 1)[1], 16))
    return out


def release(ports: Iterable[int], shm_dir: Path = SHM_DIR) -> None:
    """Unlink the lock files of ``ports``, whose listener is about to be killed.

    Once a listener is dead, Fast DDS in another process takes its port for a zombie only
    while the lock file is still there. A writer that recovers a zombie port whose dead
    listener was in the middle of a message deadlocks (eProsima/Fast-DDS#6485,
    :mod:`zo_field.launch.stall`). With the lock file gone first, nobody sees a zombie."""
    for port in ports:
        for s in _LOCKS:
            with contextlib.suppress(FileNotFoundError):
                (shm_dir / f"fastrtps_port{port}{s}").unlink()


def remove(ports: Iterable[int], shm_dir: Path = SHM_DIR) -> None:
    """Unlink every file of ``ports`` (a killed listener's): the next participant to get
    one of these port numbers creates it afresh."""
    for port in ports:
        for p in port_files(shm_dir, port):
            with contextlib.suppress(FileNotFoundError):
                p.unlink()


@contextlib.contextmanager
def reserved(ports: Iterable[int], host: str = "127.0.0.1") -> Iterator[list[int]]:
    """Keep the port numbers of a participant that has died from the next one to start,
    while the block runs; yields the ports it holds.

    A participant takes the first port numbers it can bind: a process's participant ids
    count from 0, and Fast DDS moves on to the next numbers while a port is taken
    (``RTPSDomainImpl::reserve_participant_id``, the port mutation of its receivers). A
    process that dies frees its UDP ports at once, so the agent started in its place
    could get its numbers, and with them the dead one's shared-memory port, which its
    peers still have open: seen once (2026-12-21), a respawned agent logged
    ``Failed init_port …: open_and_lock_file failed``, matched every peer and heard
    nothing for the rest of the run. Binding each UDP port here (on ``host``: it
    conflicts with a participant's bind to any address of the port) makes the new
    participant take other numbers, as a replacement started while the old process still
    lives does (:meth:`zo_field.launch.launcher.Watch.replace`). A port someone else has
    bound meanwhile is theirs and is skipped."""
    held: list[socket.socket] = []
    try:
        for port in ports:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                sock.bind((host, port))
            except OSError:
                sock.close()
                continue
            held.append(sock)
        yield [sock.getsockname()[1] for sock in held]
    finally:
        for sock in held:
            sock.close()
