"""Nodes that stall in start-up: which to restart, from the hub's "waiting" statuses.

A node process can be alive, with its executor spinning, and yet never reach the graph:
Fast DDS 2.14 (the ROS 2 Jazzy wheels) can deadlock a participant's send path when it
recovers a shared-memory port that another process's watchdog has marked as not OK. The
recovery loops for ever on an inter-process mutex it already holds
(``SharedMemManager::Port::recover_blocked_processing``: eProsima/Fast-DDS#6485, fixed by
eProsima/Fast-DDS#6497, in no release the wheels carry). Every thread that sends then waits
behind it, nothing of the node goes out, and the hub never hears it.

Measured here (2026-12-20): 4 of 24 starts of the 61-agent lattice as 63 forked processes
with a discovery server did not start. Each time one agent logged ``started`` and was never
heard. Stack dumps of three of them showed the asynchronous sender waiting on the mutex of a
port segment that another agent had just re-created, with every receive and event thread
waiting behind it. The watchdog marks a port as not OK when its listener takes more than a
second over one message, and with 63 processes discovering each other on two cores that
happens. With the restarts below, 30 of 30 such starts began (8 of them after restarts, in
40-61 s against a median of 25 s).

A related fault: an agent ready, alive, and deaf: it heard nothing all run, and the hub
held it in every iteration (3 of those 30 runs, 2 of the 20 that began before). Fast DDS
lets a process that opens an existing port check its health, and when the listener has not
woken within a second, the opener removes the segment and makes a new one under the same
name, while the listener stays on the old one (``SharedMemGlobal::open_port_internal``).
Seen here: in 4 of 6 starts a live listener mapped its own port only as a deleted file
before any restart. A stack dump of a deaf agent (2026-12-20) showed its shared-memory
listener waiting as usual, having used no CPU at all: the hub's and the field's writers
pushed into a segment it did not listen on. Restarting every node whose port was so
re-created made things worse, because each new participant opens, and checks, every peer's
port again (one start: 15 restarts); most such nodes still hear. So only a node that shows
it hears nothing is replaced, in iteration 0: the hub names the agents that have sent no
command of it for :data:`zo_msgs_py.status.UNFED_AFTER` seconds but still say their
start-up status (its ``unfed`` status), and waits for them up to
:data:`zo_msgs_py.status.START_GRACE` seconds. :func:`catch_up_restarts` picks the
processes to replace, each once, and only when they are few. The replacement runs with
``--catch-up``: it subscribes its inputs transient local, and the hub and the field offer
them so (:data:`zo_msgs_py.qos.LOCKSTEP_INPUTS`), so it gets iteration 0's inputs, sent
before it existed, and the run stays whole. A replacement can fail the same way: in 2 of 4
CI runs (2026-12-23) one never said it was ready, and the hub held its agent after 60 s.
So the hub says the unfed agents again every :data:`zo_msgs_py.status.UNFED_AFTER` seconds
while they lack their command, and a process still named :data:`CATCH_UP_RETRY` seconds
after its replacement is replaced once more (:func:`catch_up_again`), up to
:data:`MAX_CATCH_UPS` times, the launcher first saying what it was doing
(:mod:`zo_field.launch.stacks`). The deaf process is stopped with SIGINT, not
killed: its participant says it is leaving, and nobody goes on writing into its ports (after
two deaf agents were killed the hub once deadlocked in Fast DDS's port recovery). Offering
the inputs transient local costs the lockstep about a tenth of its rate, so ``zo-launch
--catch-up auto`` does it only from :data:`CATCH_UP_PROCESSES` node processes. Measured
(2026-12-21, 61 agents as 63 forked processes with a discovery server): 3 agents unfed in
26 starts and 4 made deaf on purpose, each replaced; every such run equalled the simulator.

Since 2026-12-21 a run of :data:`zo_field.launch.launcher.UDP_PROCESSES` node processes or
more with a discovery server sends its topic data over UDP (``zo-launch --transport auto``,
``zo_msgs_py/fastdds_udp.xml``), where neither fault was seen: 21 of 21 starts of 61
agents as 63 processes needed no restart and no replacement. The restarts and the catch-up
below stay for runs over shared memory (``--transport shm``, and runs of fewer processes),
and they cost nothing where nothing stalls.

The launcher cannot repair the participant, but it can replace the process. The hub's
"waiting" status names the nodes it has not heard within
:data:`zo_msgs_py.status.SILENT_AFTER` seconds (``silent``). :class:`StallWatch` turns
those statuses into the nodes to restart. A node counts as stalled when it has been silent
for :data:`STALL_AFTER` seconds, no silent node has been heard in that time either, and
the silent nodes are few (:func:`most_restarted`). So a start that is slow but moving,
like 63 cold interpreters with simple discovery, restarts nobody, nor does one where the
hub hears almost nobody: that fault is not in the silent nodes.

The launcher starts the replacement first and kills the stalled process once the new one
has its participant, so the new one cannot get the old one's port numbers, which the other
processes still have open. Before the kill it unlinks the lock files of the old process's
shared-memory ports (:func:`zo_field.launch.shm.release`), so that no other process takes
them for zombies and runs into the same loop.

The field can get stuck during the run too. Seen once (2026-12-21): four default runs
started together on a slowed host, and in the first of them, from the moment the other
runs' agents started, no agent sent a command again; every iteration waited out the
command timeout with all agents held, to the end. The field is the one node whose silence
starves every agent (none has its reading), and the hub tells it from its ground truth,
which the field sends once per iteration: when none has come for
:data:`zo_msgs_py.status.FIELD_SILENT_AFTER` seconds and the current iteration is not
answered, the hub says ``field_silent``, and the launcher replaces the field's process as
above (:meth:`zo_field.launch.launcher.Watch.restart_silent_field`). The new field answers
the next poses (the hub sends them at least every command timeout), and the agents step
again; the iterations in between stay held. The readings are a function of the seed, the
agent and the iteration (:class:`zo_field.world.sensing.Sensors`), so a new field reads
what the old one would have.

The hub itself can stall too (seen once, in ``create_publisher``): it then writes no status
at all. The launcher restarts it when it has written none for :data:`STALL_AFTER` seconds
and has used no CPU meanwhile (:func:`idle`); its bag, which holds nothing of the run yet,
is moved to ``logs/``. A hub whose main thread still runs but whose participant hears
nothing is not told apart from a slow start: the start-up deadline ends that run.

Pure standard library; the launcher feeds it (:class:`zo_field.launch.launcher.Watch`).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

#: Seconds a node must stay silent, with no silent node heard meanwhile, before the
#: launcher restarts it. In a 61-agent forked start the hub heard every node within 5 s
#: of its first status in 19 of 20 starts (2026-12-20); it says its status every 2 s.
STALL_AFTER = 10.0
#: Restarts of one node process in one start-up. After that the start-up deadline decides.
MAX_STALL_RESTARTS = 2
#: Node processes from which a lockstep run replaces unfed agents by default (``zo-launch
#: --catch-up auto``). The deaf agent was seen in starts of 63 processes (61 agents, one
#: each), never in the default run's 9; offering the inputs transient local, which the
#: replacement needs, cost the default run about a tenth of its rate (10 paired rounds of
#: 1500 iterations, 2026-12-21: median ratio 0.89, 0.81-1.09).
CATCH_UP_PROCESSES = 16
#: Seconds a replacement for an unfed agent has to catch up before, still unfed, it is
#: replaced once more (:func:`catch_up_again`), and how many replacements one agent
#: process gets in one start. A replacement that caught up did so within 2 s here; two
#: in CI (2026-12-23) never said they were ready, and the hub held their agent after its
#: 60 s (``zo_msgs_py.status.START_GRACE``): three tries fit in that time.
CATCH_UP_RETRY = 15.0
MAX_CATCH_UPS = 3


def most_restarted(expected: int) -> int:
    """The most silent nodes, of ``expected``, that are restarted: the deadlock takes one
    participant at a time, and when many nodes fall silent together the fault lies
    elsewhere (seen once: 55 of 62 nodes ready yet unheard by the hub for 18 s), where
    restarting them all only adds work."""
    return max(2, expected // 10)


#: Seconds the launcher waits for a replacement process to say ``started`` before it
#: kills the stalled one (:meth:`zo_field.launch.launcher.Watch.replace`).
REPLACEMENT_WAIT = 20.0
#: CPU seconds under which a process counts as idle over :data:`STALL_AFTER` seconds. A
#: deadlocked hub used none in 5 s (its main thread waits in ``create_publisher``); one
#: still importing or waiting for its peers uses some, however loaded the machine.
IDLE_CPU = 0.02


def idle(samples: Sequence[tuple[float, float]], now: float,
         window: float = STALL_AFTER) -> bool:
    """Whether a process used less than :data:`IDLE_CPU` CPU seconds over the last
    ``window`` seconds, from ``samples`` of (monotonic s, its CPU s) in time order (False
    while they do not reach that far back)."""
    older = [c for t, c in samples if t <= now - window]
    return bool(older) and samples[-1][1] - older[-1] < IDLE_CPU


def process_cpu(pid: int) -> float | None:
    """CPU seconds (user + system, all threads) of process ``pid``; None once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@dataclass
class StallWatch:
    """Which nodes have stalled, from the hub's successive ``silent`` lists.

    Args:
        expected: Every node the hub waits for (fully qualified names).
        after: :data:`STALL_AFTER`.
    """

    expected: frozenset[str]
    after: float = STALL_AFTER
    #: When each node now silent became so (continuously, or since its restart).
    silent_since: dict[str, float] = field(default_factory=dict)
    #: The last time a silent node was heard again (or the first status).
    progress_at: float | None = None

    def observe(self, now: float, silent: Iterable[str]) -> None:
        """One "waiting" status of the hub, seen at ``now`` (monotonic seconds)."""
        names = set(silent) & self.expected
        if self.progress_at is None or any(n not in names for n in self.silent_since):
            self.progress_at = now
        self.silent_since = {n: self.silent_since.get(n, now) for n in names}

    def stalled(self, now: float) -> set[str]:
        """The nodes to restart now (see the module docstring)."""
        if (self.progress_at is None or now - self.progress_at < self.after
                or len(self.silent_since) > most_restarted(len(self.expected))):
            return set()
        return {n for n, t in self.silent_since.items() if now - t >= self.after}

    def restarted(self, names: Iterable[str], now: float) -> None:
        """``names`` have just been restarted: each gets :attr:`after` seconds afresh, and
        the others wait for it as they would for progress."""
        for n in names:
            if n in self.silent_since:
                self.silent_since[n] = now
        self.progress_at = now


def catch_up_restarts(unfed: Iterable[str], hosts: dict[str, tuple[str, ...]],
                      replaced: Iterable[str]) -> list[str]:
    """The processes to replace for unfed agents (the hub's ``unfed`` status).

    Args:
        unfed: The nodes the hub names (fully qualified).
        hosts: Every agent process: its name → the nodes it hosts.
        replaced: The processes already replaced for this (each is, at most once).

    Returns:
        The processes hosting an unfed node and not replaced yet, in ``hosts`` order; none
        when more processes are unfed, those already replaced included, than
        :func:`most_restarted` allows of all of them: then the fault lies in what feeds
        them (the field or the hub), not in them.
    """
    if beyond_replacement(unfed, hosts, replaced):
        return []
    names, done = set(unfed), set(replaced)
    return [p for p, nodes in hosts.items() if names.intersection(nodes) and p not in done]


def catch_up_again(unfed: Iterable[str], hosts: dict[str, tuple[str, ...]],
                   replaced: dict[str, tuple[int, float]], said_at: float,
                   retry: float = CATCH_UP_RETRY, most: int = MAX_CATCH_UPS) -> list[str]:
    """The processes to replace once more: their replacement (``--catch-up``) is unfed too.

    Args:
        unfed: The nodes the hub's latest ``unfed`` status names (it says it again every
            :data:`zo_msgs_py.status.UNFED_AFTER` seconds while they lack their command).
        hosts: Every agent process: its name → the nodes it hosts.
        replaced: The processes replaced for this so far: how many times, and when last
            (Unix s).
        said_at: When the hub said that status (Unix s, its ``time``).
        retry: Seconds a replacement is given to catch up.
        most: Replacements of one process in one start, at most.

    Returns:
        The replaced processes hosting an unfed node that the hub still names ``retry``
        seconds or more after their last replacement, and replaced fewer than ``most``
        times, in ``hosts`` order.
    """
    names = set(unfed)
    return [p for p, nodes in hosts.items()
            if p in replaced and names.intersection(nodes) and replaced[p][0] < most
            and said_at - replaced[p][1] >= retry]


def beyond_replacement(unfed: Iterable[str], hosts: dict[str, tuple[str, ...]],
                       replaced: Iterable[str]) -> bool:
    """Whether more agent processes are unfed, those already replaced included, than
    :func:`most_restarted` allows of all of them (arguments as :func:`catch_up_restarts`):
    then the fault lies in what feeds them, and the launcher starts the whole system anew
    (``zo-launch --start-attempts``)."""
    names = set(unfed)
    hit = {p for p, nodes in hosts.items() if names.intersection(nodes)}
    return len(hit | set(replaced)) > most_restarted(len(hosts))
