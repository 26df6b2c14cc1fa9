"""What a node process that does not come up is doing, for the launcher's message and log.

A node that misses the start-up deadline (``zo-launch --startup-timeout``), or a
replacement that never says ``started``, is alive and yet silent; its log shows nothing
of why. Before the launcher ends it, :func:`describe` takes two looks from outside:

- the kernel's view of each of its threads (``/proc/PID/task/TID``: name, state, and the
  kernel function it sleeps in, ``wchan``), summed up on one line, so that a deadlock
  (every Fast DDS thread in ``futex_wait_queue``) reads differently from a process that
  is merely slow (threads running);
- its Python stack: the node process writes every thread's to its log on
  :data:`zo_msgs_py.runtime.STACK_SIGNAL` (:func:`zo_msgs_py.runtime.enable_stack_dumps`,
  Python's :mod:`faulthandler`, which works while the main thread is blocked in C). The
  launcher sends the signal only to a process whose signal mask shows that it catches it
  (``SigCgt`` of ``/proc/PID/status``): before the node set the handler up, the signal's
  default action would end it. It then quotes the innermost frames of the main thread.

Linux only (``/proc``); elsewhere, or for a process gone meanwhile, it says what it could
not see. Pure standard library.
"""

from __future__ import annotations

import collections
import contextlib
import os
import re
import time
from pathlib import Path

from zo_msgs_py.runtime import STACK_SIGNAL

#: How long to wait for the node's stack to appear in its log.
DUMP_WAIT = 1.0
#: How many of the main thread's innermost frames the summary quotes.
FRAMES = 4

#: faulthandler's header of one thread's stack, and one frame's line.
_THREAD = re.compile(r"^(?:Current thread|Thread) 0x[0-9a-f]+ \(most recent call first\):$")
_FRAME = re.compile(r'^\s+File "(?P<file>[^"]+)", line (?P<line>\d+) in (?P<func>\S+)$')


def catches(pid: int, signum: int = STACK_SIGNAL, proc: Path = Path("/proc")) -> bool:
    """Whether process ``pid`` has a handler for ``signum`` (bit ``signum - 1`` of
    ``SigCgt`` in its ``status``); False if it cannot be read."""
    try:
        text = (proc / str(pid) / "status").read_text()
    except OSError:
        return False
    m = re.search(r"^SigCgt:\s*([0-9a-f]+)$", text, re.M)
    return m is not None and bool(int(m.group(1), 16) >> (signum - 1) & 1)


def threads(pid: int, proc: Path = Path("/proc")) -> str:
    """One line: how many threads sleep or run where, most common first, e.g. ``9
    threads: 7 S futex_wait_queue, 1 S do_epoll_wait, 1 R``; empty if the process is gone."""
    try:
        tids = os.listdir(proc / str(pid) / "task")
    except OSError:
        return ""
    seen: collections.Counter[str] = collections.Counter()
    for tid in tids:
        task = proc / str(pid) / "task" / tid
        with contextlib.suppress(OSError, IndexError):
            state = (task / "stat").read_text().rsplit(")", 1)[1].split()[0]
            wchan = (task / "wchan").read_text().strip()
            seen[f"{state} {wchan}" if wchan not in ("", "0") else state] += 1
    parts = [f"{count} {where}" for where, count in seen.most_common()]
    return f"{sum(seen.values())} threads: {', '.join(parts)}" if seen else ""


def main_thread_frames(dump: str, frames: int = FRAMES) -> list[str]:
    """The innermost ``frames`` frames of the main thread in a faulthandler dump, as
    ``file:line in func`` (the main thread is listed last: faulthandler lists the newest
    thread first)."""
    blocks: list[list[str]] = []
    for line in dump.splitlines():
        if _THREAD.match(line):
            blocks.append([])
        elif blocks and (m := _FRAME.match(line)):
            blocks[-1].append(f"{Path(m['file']).name}:{m['line']} in {m['func']}")
    return blocks[-1][:frames] if blocks else []


def request_dump(pid: int, log: Path, wait: float = DUMP_WAIT) -> str:
    """Make ``pid`` write its Python stacks to ``log`` (its own log, which it appends
    to) and return what it wrote; empty if it does not catch :data:`STACK_SIGNAL` or
    wrote nothing within ``wait`` seconds."""
    if not catches(pid):
        return ""
    try:
        start = log.stat().st_size
    except OSError:
        start = 0
    try:
        os.kill(pid, STACK_SIGNAL)
    except ProcessLookupError:
        return ""
    deadline, text, size = time.monotonic() + wait, "", -1
    while time.monotonic() < deadline:
        time.sleep(0.05)
        with contextlib.suppress(OSError):
            with open(log, "rb") as f:
                f.seek(start)
                new = f.read()
            text = new.decode(errors="replace")
            if text and len(new) == size:  # written, and no longer growing
                break
            size = len(new)
    return text


def describe(pid: int, log: Path) -> str:
    """What process ``pid`` (whose output goes to ``log``) is doing: its threads and its
    main thread's innermost Python frames, on one line."""
    where = threads(pid)
    if not where:
        return f"pid {pid}: gone"
    frames = main_thread_frames(request_dump(pid, log))
    python = (f"; Python, innermost first: {' < '.join(frames)} (every thread's stack in "
              f"{log})" if frames else "; no Python stack (it does not catch "
              f"{STACK_SIGNAL.name} yet, or wrote none within {DUMP_WAIT:g} s)")
    return f"pid {pid}: {where}{python}"
