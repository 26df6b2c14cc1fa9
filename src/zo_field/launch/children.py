"""How every node process the launcher starts is set up before it runs: it dies with its
parent, it leads a process group of its own in the launcher's session, and it runs under
the run's CPU scheduling policy.

Both are set between fork and exec (``subprocess.Popen(preexec_fn=...)``), before the
process has any thread, so every thread it creates later (rclpy's, Fast DDS's) inherits
them; a node forked by the fork server inherits the server's.

Scheduling: ``batch`` (Linux ``SCHED_BATCH``, as ``chrt --batch 0`` sets it; the
lockstep's default) or ``normal`` (``SCHED_OTHER``; real time's default). Under
``normal`` a thread woken by a message preempts the thread that is running, so every
publish of a burst (the hub's n poses, the field's n measurements) hands the core to a
reader that wakes for that one message, and the publisher resumes later. A
``SCHED_BATCH`` thread preempts less often on wake-up: the publisher finishes more of its
bursts, and the readers then find several messages at once (it does not end preemption:
see docs/benchmarks.md). The lockstep's work is the same; its
processes wake about half as often, and the default run goes about a third faster
(docs/benchmarks.md, "Scheduling"). Batch keeps the nice value and the fair share of CPU;
it asks for no privilege. A node under batch also puts Fast DDS's timer thread under
``SCHED_IDLE`` once the run has begun (:func:`zo_msgs_py.runtime.demote_event_threads`):
woken for every reader of every sample written, it had been the publishers' most
frequent preemptor.

Process group, not session: a node is the leader of its own process group, so a Ctrl-C in
the launcher's terminal reaches the launcher alone, which stops the nodes in order; but it
stays in the launcher's session. Linux puts each session in an *autogroup* of its own
(``/proc/sys/kernel/sched_autogroup_enabled``, on by default) and schedules the groups
against each other before the threads within them: nodes that each started a session
(``start_new_session``, as the launcher did until 2026-12-18) were nine task groups on two
cores, and their publishers were switched out in the middle of a burst for threads of
other groups (the field's main thread 0.96 times per iteration against 0.1 in one group,
``perf record -e sched:sched_switch``). In one session the default lockstep runs 1.15× as
fast (four rounds of 1500 iterations, alternating: 1.17, 1.13, 1.17, 1.09). The run as a
whole now shares one group's CPU with whatever else runs in the launcher's session.

Pure standard library.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
from collections.abc import Callable

#: The policies ``zo-launch --scheduling`` offers, and their Linux constants.
POLICIES = {"batch": getattr(os, "SCHED_BATCH", 3), "normal": getattr(os, "SCHED_OTHER", 0)}
#: The default policy per mode: throughput for the lockstep, whose iterations are bursts of
#: messages; wake-up latency for real time, whose agents step on their own timers (at 5 Hz
#: the group reached the path 1–3 s later under batch, 2 runs of each, docs/realtime.md).
DEFAULT_POLICY = "batch"
DEFAULT_POLICIES = {"lockstep": DEFAULT_POLICY, "realtime": "normal"}
_PR_SET_PDEATHSIG = 1


def _check(policy: str) -> None:
    if policy not in POLICIES:
        raise ValueError(f"scheduling policy must be one of {', '.join(POLICIES)}, "
                         f"got {policy!r}")


def die_with_parent() -> None:
    """Ask the kernel to SIGKILL this process when its parent dies (Linux
    ``PR_SET_PDEATHSIG``), so that no node outlives a killed launcher."""
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)


def set_policy(policy: str, pid: int = 0) -> None:
    """Put process (thread) ``pid`` (0: the caller) under scheduling ``policy``.

    Raises:
        ValueError: If ``policy`` is not one of :data:`POLICIES`.
        OSError: If the system refuses (it does not for these two policies on Linux).
    """
    _check(policy)
    if hasattr(os, "sched_setscheduler"):  # Linux; elsewhere the system's default stays
        os.sched_setscheduler(pid, POLICIES[policy], os.sched_param(0))


def own_process_group() -> None:
    """Make this process the leader of a new process group in its session (``setpgid(0,
    0)``): out of reach of the terminal's Ctrl-C, in the launcher's autogroup (see the
    module docstring)."""
    os.setpgid(0, 0)


def setup(policy: str) -> Callable[[], None]:
    """The ``preexec_fn`` of a node process: :func:`die_with_parent`,
    :func:`own_process_group` and ``policy``.

    Raises:
        ValueError: If ``policy`` is not one of :data:`POLICIES` (here, in the parent,
            not in the child).
    """
    _check(policy)

    def preexec() -> None:  # runs in the child between fork and exec
        die_with_parent()
        own_process_group()
        set_policy(policy)

    return preexec
