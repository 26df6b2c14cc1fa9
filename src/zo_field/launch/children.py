"""How every node process the launcher starts is set up before it runs: it dies with its
parent, it leads a process group of its own in the launcher's session, and it runs under
the run's CPU scheduling policy and, an agent process on a crowded host, a nice value.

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
frequent preemptor. Not in a run of more than :data:`DEMOTE_PER_CORE` node processes per
core (:func:`event_threads_env`): there the participants' own traffic keeps every core
busy before iteration 0 and after it, so a thread under ``SCHED_IDLE`` hardly runs at all,
and while it waits it may hold a lock of its participant that the participant's receive
thread needs. 127 agents as 129 processes (64 per core), 200 iterations, 2026-12-22: an
agent's receive thread was found waiting on a futex with 4.5 MB of datagrams queued on its
socket while the event thread, runnable, did not run (``/proc/PID/task/*/wchan``, ``ss
-uam``); the agents stopped answering, then the field did, and two such runs started 100 s
apart both stood still for good (at iterations 6 and 186, every agent held in every
iteration). With the threads kept under batch the same two runs ended whole (one held 298
agent-iterations while the other started); with them at nice 19 instead of ``SCHED_IDLE``
the first stood still again. Alone, a run goes at 4.0-4.7 it/s demoted (4 runs) and at 3.9
with the threads kept (one started after 107 s; one started after 40 s, while discovery
still ran, went at 1.0). At 63 processes (32 per core) demoting them still pays: 61 agents
ran 300 iterations at 12.4 and 12.2 it/s against 10.0 and 11.0 with them kept
(alternating, 2026-12-22).

Agents' nice value: on a host of more than :data:`DEMOTE_PER_CORE` node processes per
core, every agent process runs at nice :data:`AGENT_NICE` (:func:`agent_nice`; ``zo-launch
--agent-nice``), the field and the hub at 0. Linux shares a core between runnable threads
by weight, one thread as much as another at the same nice value; but the hub and the field
each serve every agent (the hub sends n poses and takes n commands per iteration, and takes
the statuses of all n nodes before the start), so among 127 agent processes they got a
127th of what they needed. 127 agents as 129 processes, 2026-12-24: with every process at
nice 0 the hub's receive socket stood full (8 MiB) and dropped 45,000-52,000 datagrams
in starts that then failed, as the hub heard the ready nodes only now and then (the same
node silent for 6 s, then 50 s); 3 of 9 starts had every node ready, after 92-96 s, and
one run of 200 iterations took 322 s with 604 agent-iterations held. With the agents at
nice 10 (weight 110 against 1024), 5 of 6 starts had every node ready, after 38-61 s, and
ran 200 iterations in 53-73 s (0-99 agent-iterations held; docs/ros_graph.md, "More than
100 processes on one host"). Raising a nice value
needs no privilege. Below the threshold the agents keep nice 0: there the nodes are few
enough that the fair share served them (the 9-process default run, 61 agents as 63
processes at 12-14 it/s).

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

Pure standard library (and :mod:`zo_msgs_py.environment`, which is too).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
from collections.abc import Callable

from zo_msgs_py.environment import EVENT_THREADS_VAR

#: The policies ``zo-launch --scheduling`` offers, and their Linux constants.
POLICIES = {"batch": getattr(os, "SCHED_BATCH", 3), "normal": getattr(os, "SCHED_OTHER", 0)}
#: The default policy per mode: throughput for the lockstep, whose iterations are bursts of
#: messages; wake-up latency for real time, whose agents step on their own timers (at 5 Hz
#: the group reached the path 1–3 s later under batch, 2 runs of each, docs/realtime.md).
DEFAULT_POLICY = "batch"
DEFAULT_POLICIES = {"lockstep": DEFAULT_POLICY, "realtime": "normal"}
_PR_SET_PDEATHSIG = 1
#: Node processes per core above which Fast DDS's event threads stay under the process's
#: policy instead of ``SCHED_IDLE`` (see the module docstring).
DEMOTE_PER_CORE = 40


#: The nice value of every agent process beyond :data:`DEMOTE_PER_CORE` node processes per
#: core (see the module docstring); the field and the hub keep 0.
AGENT_NICE = 10
#: The range of ``zo-launch --agent-nice`` (Linux's nice values that need no privilege).
NICE_RANGE = range(0, 20)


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


def nice_problem(nice: object) -> str | None:
    """What is wrong with ``nice`` as a nice value (naming it), or ``None`` if it is one of
    :data:`NICE_RANGE`."""
    if isinstance(nice, int) and nice in NICE_RANGE:
        return None
    return (f"nice value must be an integer from {NICE_RANGE.start} to {NICE_RANGE.stop - 1}, "
            f"got {nice!r}")


def check_nice(nice: int) -> None:
    """Raises ValueError with :func:`nice_problem`'s message if ``nice`` is not in
    :data:`NICE_RANGE`."""
    problem = nice_problem(nice)
    if problem:
        raise ValueError(problem)


def set_nice(nice: int) -> None:
    """Raise the calling thread's nice value to ``nice`` (never lower it: that would need
    privilege), before it creates the threads that inherit it; 0 leaves it as it is.

    Raises:
        ValueError: If ``nice`` is not in :data:`NICE_RANGE`.
    """
    check_nice(nice)
    now = os.getpriority(os.PRIO_PROCESS, 0)
    if nice > now:
        os.nice(nice - now)


def setup(policy: str, nice: int = 0) -> Callable[[], None]:
    """The ``preexec_fn`` of a node process: :func:`die_with_parent`,
    :func:`own_process_group`, ``policy`` and ``nice`` (:func:`set_nice`).

    Raises:
        ValueError: If ``policy`` is not one of :data:`POLICIES`, or ``nice`` is out of
            :data:`NICE_RANGE` (here, in the parent, not in the child).
    """
    _check(policy)
    check_nice(nice)

    def preexec() -> None:  # runs in the child between fork and exec
        die_with_parent()
        own_process_group()
        set_policy(policy)
        set_nice(nice)

    return preexec


def event_threads_env(processes: int, cores: int | None = None) -> dict[str, str]:
    """What a run of ``processes`` node processes on ``cores`` cores (default: this
    machine's) adds to its nodes' environment: ``ZO_EVENT_THREADS=keep`` beyond
    :data:`DEMOTE_PER_CORE` processes per core (see the module docstring), else nothing.

    Raises:
        ValueError: If ``processes`` or ``cores`` is not a positive count.
    """
    return {EVENT_THREADS_VAR: "keep"} if _crowded(processes, cores) else {}


def agent_nice(processes: int, cores: int | None = None) -> int:
    """The nice value of the agent processes of a run of ``processes`` node processes on
    ``cores`` cores (default: this machine's): :data:`AGENT_NICE` beyond
    :data:`DEMOTE_PER_CORE` processes per core (see the module docstring), else 0.

    Raises:
        ValueError: If ``processes`` or ``cores`` is not a positive count.
    """
    return AGENT_NICE if _crowded(processes, cores) else 0


def _crowded(processes: int, cores: int | None) -> bool:
    """Whether ``processes`` node processes are more than :data:`DEMOTE_PER_CORE` per core
    of ``cores`` (default: this machine's).

    Raises:
        ValueError: If ``processes`` or ``cores`` is not a positive count.
    """
    if cores is None:
        cores = (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                 else os.cpu_count() or 1)
    if processes < 1 or cores < 1:
        raise ValueError(f"processes and cores must be ≥ 1, got {processes} and {cores}")
    return processes > DEMOTE_PER_CORE * cores
