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
(:func:`clean`; with the segments below in one call, :func:`clean_all`): a port is a
zombie when no process holds its lock file (or the lock file is gone), and every file of it
is older than :data:`MIN_AGE` (a port being created right now, whose lock is not yet taken,
is left alone). It looks only at the port numbers of its
own domain, whose id it holds (:class:`zo_field.launch.launcher.DomainLock`), and at the
host-wide range below the first domain's (:data:`HOST_PORTS`), where each participant of
the LOCALHOST discovery range also listens (observed: UDP and SHM port 7000 + its index).
The test suite does the same for the domains its tests use, once per session
(``test/conftest.py``).

Each participant also has a segment ``/dev/shm/fastrtps_<16 hex digits>``, the memory its
samples are written to (about 0.5-0.7 MB here), and its lock file ``…_el``, which it holds
while it lives. A killed participant leaves both behind, and Fast DDS never removes them:
on this machine (2026-12-24) 5,411 such segments, 2.9 GB of memory in ``/dev/shm``, had
piled up over a day of tests and benchmarks, each bench adding about 200 (the nodes of the
starts it lets fail, and of 129-process runs killed at their end). A new participant never
opens an old segment (each gets a new random name), so they cost only memory, but that is not
given back until the host restarts. So the launcher removes every zombie segment
(:func:`clean_segments`: the lock file held by nobody, every file older than
:data:`MIN_AGE`) before its nodes start and again once they are gone, as the wheels'
``fastdds shm clean`` does, but with the age guard, since another run on the host may be
creating one now; the test suite does before its tests.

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
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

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
_SEGMENT_FILE = re.compile(r"fastrtps_[0-9a-f]{16}")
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
    out = []
    for name in _listed(shm_dir):
        m = _PORT_FILE.fullmatch(name)
        if m is None or not any(int(m.group(1)) in r for r in wanted):
            continue
        port = int(m.group(1))
        if _is_zombie(port_files(shm_dir, port), [shm_dir / f"{name}{s}" for s in _LOCKS],
                      now, min_age):
            out.append(port)
    return sorted(out)


def _listed(shm_dir: Path) -> list[str]:
    try:
        return os.listdir(shm_dir)
    except FileNotFoundError:
        return []


def _is_zombie(files: list[Path], locks: list[Path], now: float, min_age: float) -> bool:
    """Whether no live process holds any of ``locks`` and no one of ``files`` is younger
    than ``min_age`` s (one being created may not be locked yet); not if a file went
    meanwhile (its owner removed it)."""
    try:
        if any(now - p.stat().st_mtime < min_age for p in files):
            return False
    except FileNotFoundError:
        return False
    return not any(_locked(p) for p in locks)


def clean(ranges: Iterable[range], shm_dir: Path = SHM_DIR, min_age: float = MIN_AGE,
          now: float | None = None) -> list[int]:
    """Remove every file of the zombie ports of ``ranges``; returns those ports."""
    ports = zombie_ports(ranges, shm_dir, min_age, now)
    remove(ports, shm_dir)
    return ports


def zombie_segments(shm_dir: Path = SHM_DIR, min_age: float = MIN_AGE,
                    now: float | None = None) -> list[str]:
    """The names of the participants' segments in ``shm_dir`` whose lock file ``…_el``
    no live process holds (or that have none), and no file of which is younger than
    ``min_age`` seconds, sorted."""
    now = time.time() if now is None else now
    out = []
    for name in _listed(shm_dir):
        if _SEGMENT_FILE.fullmatch(name) is None:
            continue
        lock = shm_dir / f"{name}_el"
        files = [shm_dir / name, *([lock] if lock.exists() else [])]
        if _is_zombie(files, [lock], now, min_age):
            out.append(name)
    return sorted(out)


def clean_segments(shm_dir: Path = SHM_DIR, min_age: float = MIN_AGE,
                   now: float | None = None) -> tuple[int, int]:
    """Remove every zombie segment (:func:`zombie_segments`) and its lock file; returns
    how many segments, and their bytes."""
    count = freed = 0
    for name in zombie_segments(shm_dir, min_age, now):
        for path in (shm_dir / name, shm_dir / f"{name}_el"):
            with contextlib.suppress(FileNotFoundError):
                freed += path.stat().st_size
                path.unlink()
        count += 1
    return count, freed


@dataclass(frozen=True)
class Cleaned:
    """What :func:`clean_all` removed."""

    #: The zombie ports, in increasing order.
    ports: list[int]
    #: How many zombie segments, and their bytes.
    segments: int
    freed: int

    def __bool__(self) -> bool:
        return bool(self.ports or self.segments)


def clean_all(ranges: Iterable[range], shm_dir: Path = SHM_DIR, min_age: float = MIN_AGE,
              now: float | None = None) -> Cleaned:
    """Remove the zombie ports of ``ranges`` (:func:`clean`) and every zombie segment on
    the host (:func:`clean_segments`), as the launcher does before and after its run."""
    ports = clean(ranges, shm_dir, min_age, now)
    return Cleaned(ports, *clean_segments(shm_dir, min_age, now))


def lock_ports(pid: int, proc: Path = Path("/proc")) -> list[int]:
    """The SHM ports process ``pid`` listens on: those whose lock file it holds locked
    (``flock``, as ``/proc/locks`` lists it), so never a port whose lock file it has only
    open for a moment, testing another's port for a zombie (``Port::is_zombie``).

    Not only the numbers of its UDP ports: a participant's shared-memory and UDP receivers
    move past taken numbers each on its own (``RTPSParticipantImpl::createReceiverResources``).
    Seen here (2026-12-21): in a default run, two of the nine processes had their port of
    the host-wide range (:data:`HOST_PORTS`) at one number for shared memory and another for
    UDP (7002 and 7003, 7003 and 7002), and so had each of 5 agents respawned before
    :func:`held` kept the dead one's numbers (7008 and 7009, for example)."""
    return participant_ports(pid, proc)[0]


def own_segments(pid: int, proc: Path = Path("/proc")) -> list[str]:
    """The names of the segments process ``pid``'s participants own: those whose lock file
    it has open and holds an ``flock`` on (it also maps its peers' segments, to read what
    they write, but holds none of their locks)."""
    held = _flocked_inodes(pid, proc)
    try:
        fds = list((proc / str(pid) / "fd").iterdir())
    except OSError:  # gone, or not ours to read
        return []
    out = []
    for fd in fds:
        try:
            m = _SEGMENT_LOCK.fullmatch(os.readlink(fd))
            if m is not None and fd.stat().st_ino in held:
                out.append(m.group(1))
        except OSError:  # closed meanwhile
            continue
    return sorted(out)


def bound_ports(pid: int, proc: Path = Path("/proc")) -> list[int]:
    """The UDP ports process ``pid`` has bound that are its participant's alone: all but
    the ports every participant of a domain shares, its multicast ports (offsets 0 and 1
    of the domain's 250)."""
    return participant_ports(pid, proc)[1]


def participant_ports(pid: int, proc: Path = Path("/proc")) -> tuple[list[int], list[int]]:
    """Process ``pid``'s :func:`lock_ports` and :func:`bound_ports`, from one look at its
    open files."""
    locks, sockets = _open_ports(pid, proc)
    held = _flocked_inodes(pid, proc) if locks else set()
    udp = udp_ports(sockets, proc) if sockets else set()
    return (sorted({port for port, inode in locks if inode in held}),
            sorted(p for p in udp if p < PORT_BASE or (p - PORT_BASE) % DOMAIN_GAIN > 1))


def _open_ports(pid: int, proc: Path) -> tuple[set[tuple[int, int]], set[int]]:
    """((SHM port, inode) of each lock file process ``pid`` has open, inodes of its
    sockets)."""
    locks: set[tuple[int, int]] = set()
    sockets: set[int] = set()
    try:
        fds = list((proc / str(pid) / "fd").iterdir())
    except OSError:  # gone, or not ours to read
        return locks, sockets
    for fd in fds:
        try:
            target = os.readlink(fd)
            m = _LOCK_TARGET.fullmatch(target)
            if m is not None:
                locks.add((int(m.group(1)), fd.stat().st_ino))
        except OSError:  # closed meanwhile
            continue
        m = _SOCKET.fullmatch(target)
        if m is not None:
            sockets.add(int(m.group(1)))
    return locks, sockets


def _flocked_inodes(pid: int, proc: Path) -> set[int]:
    """The inodes of the files process ``pid`` holds an ``flock`` on (``/proc/locks``:
    ``N: FLOCK ADVISORY WRITE|READ PID MAJ:MIN:INODE …``; a waiter's line has ``->``)."""
    try:
        lines = (proc / "locks").read_text().splitlines()
    except OSError:
        return set()
    out: set[int] = set()
    for line in lines:
        f = line.split()
        if len(f) > 5 and f[1] == "FLOCK" and f[4] == str(pid):
            out.add(int(f[5].rsplit(":", 1)[1]))
    return out


_LOCK_TARGET = re.compile(r".*/fastrtps_port(\d+)(?:_el|_sl)")
_SEGMENT_LOCK = re.compile(r".*/(fastrtps_[0-9a-f]{16})_el")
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
def held(ports: Iterable[int], shm_dir: Path = SHM_DIR) -> Iterator[list[int]]:
    """Keep the SHM port numbers of a participant that has died from the next one to
    start, while the block runs, then remove every file of them; yields the ports held.

    Fast DDS re-creates a port whose lock file nobody holds (a zombie,
    ``SharedMemGlobal::open_port_internal``), but moves past one whose lock is held. So
    the block holds an exclusive ``flock`` on each port's lock files, ``_el`` and ``_sl``,
    creating those that are missing once the existing ones are held. A port whose lock
    another process holds now is theirs: skipped, and left as it is. On leaving, the
    lock files are unlinked while still held, so that nobody takes the port for a zombie
    in between (:func:`release`), then its other files (:func:`remove`)."""
    kept: dict[int, list[tuple[Path, BinaryIO]]] = {}
    try:
        for port in ports:
            paths = [shm_dir / f"fastrtps_port{port}{s}" for s in _LOCKS]
            mine = _hold([p for p in paths if p.exists()], create=False)
            if mine is not None:
                more = _hold([p for p in paths if not p.exists()], create=True)
                kept[port] = mine + (more or [])
        yield sorted(kept)
    finally:
        release(kept, shm_dir)  # while still held
        for files in kept.values():
            for _, f in files:
                f.close()
        remove(kept, shm_dir)


def _hold(paths: list[Path], create: bool) -> list[tuple[Path, BinaryIO]] | None:
    """Take an exclusive ``flock`` on each of ``paths`` (opening it, or creating it with
    ``create``); ``None``, with none held, if another process holds one of them."""
    out: list[tuple[Path, BinaryIO]] = []
    for path in paths:
        try:
            f = open(path, "ab" if create else "rb")
        except FileNotFoundError:  # removed meanwhile: nothing to hold
            continue
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            for _, g in out:
                g.close()
            return None
        out.append((path, f))
    return out


@contextlib.contextmanager
def reserved(ports: Iterable[int], host: str = "127.0.0.1") -> Iterator[list[int]]:
    """Keep the port numbers of a participant that has died from the next one to start,
    while the block runs; yields the ports it holds.

    A participant takes the first port numbers it can bind: a process's participant ids
    count from 0, and Fast DDS moves on to the next numbers while a port is taken
    (the port mutation of ``RTPSParticipantImpl::createReceiverResources``). A
    process that dies frees its UDP ports at once, so the agent started in its place
    could get its numbers, and with them the dead one's shared-memory port, which its
    peers still have open: seen once (2026-12-21), a respawned agent logged
    ``Failed init_port …: open_and_lock_file failed``, matched every peer and heard
    nothing for the rest of the run. Binding each UDP port here (on ``host``: it
    conflicts with a participant's bind to any address of the port) makes the new
    participant's UDP receivers take other numbers, as a replacement started while the
    old process still lives does (:meth:`zo_field.launch.launcher.Watch.replace`); its
    shared-memory receivers pick their numbers on their own, and :func:`held` keeps the
    dead one's from them. A port someone else has bound meanwhile is theirs and is
    skipped."""
    socks: list[socket.socket] = []
    try:
        for port in ports:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                sock.bind((host, port))
            except OSError:
                sock.close()
                continue
            socks.append(sock)
        yield [sock.getsockname()[1] for sock in socks]
    finally:
        for sock in socks:
            sock.close()
