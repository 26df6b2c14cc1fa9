"""Helpers for multi-process tests: real node processes, real Fast DDS, an isolated domain.

Each test gets its own ``ROS_DOMAIN_ID`` and localhost-only discovery; every process it
starts is ended by PID (SIGINT, then SIGKILL) when the test ends.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from zo_msgs_py import runtime
from zo_msgs_py.status import STATUS_FILE, StatusReader

#: The ROS domains the tests take, one per test, from one that depends on the process (two
#: sessions at once rarely meet) up to LAST_DOMAIN and round again from FIRST_DOMAIN: Fast
#: DDS refuses a domain above 232, and above 230 the port numbers of a participant that
#: moves past taken ones can exceed 65535 (``test_participant_ports.py``). Counting on
#: without a bound, the 75 tests that take one ran past 232 on some process ids.
FIRST_DOMAIN, LAST_DOMAIN = 120, 230
_domains = (FIRST_DOMAIN + (os.getpid() % 50 + i) % (LAST_DOMAIN - FIRST_DOMAIN + 1)
            for i in itertools.count())


def wait_for(predicate: Callable[[], bool], timeout: float, what: str,
             period: float = 0.05) -> None:
    """Poll ``predicate`` until it holds; fail naming ``what`` after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(period)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def thread_policies(pid: int) -> set[tuple[bool, int]]:
    """The CPU scheduling policies of the threads of process ``pid``, each with whether
    the thread is one of Fast DDS's event threads."""
    out = set()
    for task in os.listdir(f"/proc/{pid}/task"):
        with contextlib.suppress(OSError):  # a thread that ended meanwhile
            comm = Path(f"/proc/{pid}/task/{task}/comm").read_text()
            out.add((comm.startswith(runtime.EVENT_THREAD_PREFIX),
                     os.sched_getscheduler(int(task))))
    return out


#: A running lockstep node's threads: every one under SCHED_BATCH, Fast DDS's event thread
#: under SCHED_IDLE once the run has begun (runtime.demote_event_threads).
LOCKSTEP_POLICIES = {(False, os.SCHED_BATCH), (True, os.SCHED_IDLE)}


def alive(pid: int) -> bool:
    """Whether a process exists and is not a zombie."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


class LaunchedRun:
    """A ``zo-launch`` process and its run folder."""

    def __init__(self, runs: Path, name: str, domain: int | None, args: list[str],
                 extra_env: dict[str, str] | None = None) -> None:
        """``domain`` None lets the launcher choose its own (then read :attr:`domain` from
        its output once it has started); ``extra_env``: more environment for the launcher
        (and so its nodes)."""
        self.folder = runs / name
        self.domain = domain
        env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1",
                   **(extra_env or {}))
        chosen = [] if domain is None else ["--domain-id", str(domain)]
        if domain is not None:
            env["ROS_DOMAIN_ID"] = str(domain)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "zo_field.launch", "--runs-dir", str(runs), "--name", name,
             *chosen, *args],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
        self.output = ""
        self.status = StatusReader(self.folder / STATUS_FILE)

    def pids(self) -> dict[str, int]:
        path = self.folder / "pids.json"
        return json.loads(path.read_text()) if path.exists() else {}

    def iteration(self) -> int:
        """The newest iteration on the run's status channel (−1 before any)."""
        self.status.poll()
        return self.status.iteration()

    def wait(self, timeout: float) -> int:
        try:
            out, _ = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise
        self.output = out.decode(errors="replace")
        return self.proc.returncode

    def kill(self) -> None:
        """End the launcher and every child it recorded, by PID."""
        for pid in [self.proc.pid, *self.pids().values()]:
            if alive(pid):
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass


@pytest.fixture
def domain() -> int:
    """A ROS domain of the test's own (processes it starts need the same isolation)."""
    return next(_domains)


@pytest.fixture
def launched(tmp_path: Path) -> Iterator[Callable[..., LaunchedRun]]:
    runs: list[LaunchedRun] = []

    def start(*args: str, name: str = "run", env: dict[str, str] | None = None) -> LaunchedRun:
        run = LaunchedRun(tmp_path / "runs", name, next(_domains), list(args), env)
        runs.append(run)
        return run

    yield start
    for run in runs:
        if run.proc.poll() is None:
            run.proc.send_signal(signal.SIGINT)
            try:
                run.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                pass
        run.kill()
