"""The launcher's look at a node process that does not come up (zo_field.launch.stacks):
real processes, signalled and read through /proc."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from zo_field.launch import stacks
from zo_msgs_py.runtime import STACK_SIGNAL

#: A process like a node's: stack dumps on, then its main thread blocked inside C while
#: holding the GIL (ctypes.PyDLL does not release it), as in a participant stuck in Fast
#: DDS, beside a second Python thread.
STUCK = """
import ctypes, sys, threading, time
from zo_msgs_py import runtime
runtime.enable_stack_dumps()
threading.Thread(target=time.sleep, args=(60,), daemon=True).start()
def stuck_in_c():
    print("ready", flush=True)
    while True:  # a signal ends libc's sleep early
        ctypes.PyDLL(None).sleep(60)
stuck_in_c()
"""
#: A process that never set a handler up: the signal's default action would end it.
PLAIN = "import time\nprint('ready', flush=True)\ntime.sleep(60)\n"


@pytest.fixture
def spawn(tmp_path: Path) -> Iterator:
    procs: list[subprocess.Popen[bytes]] = []

    def start(code: str) -> tuple[subprocess.Popen[bytes], Path]:
        log = tmp_path / f"node_{len(procs)}.log"
        with open(log, "ab") as out:
            proc = subprocess.Popen([sys.executable, "-c", code], stdout=out, stderr=out)
        procs.append(proc)
        deadline = time.monotonic() + 60
        while "ready" not in log.read_text() and time.monotonic() < deadline:
            assert proc.poll() is None, log.read_text()
            time.sleep(0.02)
        return proc, log

    yield start
    for p in procs:
        p.kill()
        p.wait()


def test_a_node_blocked_in_c_shows_its_threads_and_its_python_frames(spawn) -> None:
    proc, log = spawn(STUCK)
    assert stacks.catches(proc.pid)
    line = stacks.describe(proc.pid, log)
    assert line.startswith(f"pid {proc.pid}: ") and " threads: " in line, line
    assert " S " in line  # its threads sleep in the kernel (wchan named)
    # The main thread's innermost frame is the one that called into C; the dump is in
    # the log, with the other thread's stack too.
    assert "Python, innermost first: <string>:9 in stuck_in_c < <string>:10 in <module>" \
        in line, line
    assert log.read_text().count("(most recent call first)") == 2
    assert proc.poll() is None  # the dump did not end it


def test_a_process_that_does_not_catch_the_signal_is_not_sent_it(spawn) -> None:
    proc, log = spawn(PLAIN)
    assert not stacks.catches(proc.pid)
    line = stacks.describe(proc.pid, log)
    assert f"no Python stack (it does not catch {STACK_SIGNAL.name} yet" in line, line
    time.sleep(0.2)
    assert proc.poll() is None  # SIGUSR1's default action would have ended it


def test_a_stopped_process_is_described_without_waiting_for_ever(spawn) -> None:
    proc, log = spawn(STUCK)
    os.kill(proc.pid, signal.SIGSTOP)
    t0 = time.monotonic()
    line = stacks.describe(proc.pid, log)
    assert time.monotonic() - t0 < stacks.DUMP_WAIT + 1.0
    assert "T do_signal_stop" in line and "no Python stack" in line, line


def test_a_process_that_is_gone_says_so(tmp_path: Path) -> None:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    assert stacks.threads(proc.pid) == ""
    assert stacks.describe(proc.pid, tmp_path / "none.log") == f"pid {proc.pid}: gone"


def test_the_main_thread_is_the_last_stack_of_a_dump() -> None:
    dump = ('Thread 0x00007f0000000002 (most recent call first):\n'
            '  File "/usr/lib/python3.11/threading.py", line 324 in wait\n\n'
            'Current thread 0x00007f0000000001 (most recent call first):\n'
            '  File "/x/rclpy/node.py", line 260 in __init__\n'
            '  File "/x/zo_agent/ros/node.py", line 100 in __init__\n'
            '  File "/x/a.py", line 1 in f\n  File "/x/b.py", line 2 in g\n'
            '  File "/x/c.py", line 3 in h\n')
    assert stacks.main_thread_frames(dump) == [
        "node.py:260 in __init__", "node.py:100 in __init__", "a.py:1 in f", "b.py:2 in g"]
    assert stacks.main_thread_frames("") == []


def test_catches_reads_the_signal_mask(tmp_path: Path) -> None:
    (tmp_path / "7").mkdir()
    (tmp_path / "7" / "status").write_text("Name:\tx\nSigCgt:\t0000000000000200\n")
    assert stacks.catches(7, signal.SIGUSR1, proc=tmp_path)  # bit 9: signal 10
    assert not stacks.catches(7, signal.SIGUSR2, proc=tmp_path)
    assert not stacks.catches(8, signal.SIGUSR1, proc=tmp_path)
