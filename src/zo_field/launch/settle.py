"""Iteration 0 after DDS discovery has settled: when the launcher opens the hub's start gate.

Every node says it is ready once its own endpoints are matched, but in a run of many
processes DDS discovery goes on for seconds after that: each participant still learns of
every other (on ``ros_discovery_info``, the one topic all of them share) and of endpoints it
does not match. Measured here (2026-12-24, 127 agents as 129 forked processes with a
discovery server, two starts): both cores were busy before iteration 0 and stayed so, the
discovery server the busiest process for 10 s after it. The first iterations took up to
6 s each (0.55-5.96 s); agents missed the hub's 5 s command timeout in iteration 5 of one
start and in iterations 2 and 3 of the other, and were held (64 and 47 agent-iterations),
so the runs left the simulator's path. Once the cores were free, 5-7 iterations in, an
iteration took 0.2-0.3 s.

So with ``zo-launch --settle`` (by default from :data:`SETTLE_PROCESSES` node processes)
the hub's ``start_gate`` is a file of the run folder. Once the hub says every node is ready
(its ``ready`` status), the launcher samples the CPU of every node process and of the
discovery server, and makes the file when they used less than :data:`SETTLE_CORES` cores
over the last :data:`SETTLE_WINDOW` seconds: discovery is over, the nodes idle. If they do
not get that quiet within :data:`SETTLE_MAX` seconds, it opens the gate all the same and
says so; the start-up deadline (``--startup-timeout``) is that much longer once every node
is ready. The start-up then includes the settling, as it should: the system is not up
while it is still discovering itself. The same 127-agent start with it: every node was
ready 86 s after the launch, and both cores stayed busy for 28 s more, then fell to under
one within a second; the gate opened at 0.61 cores, and the 200 iterations took 43.1 s
(against 54.9 and 61.8 s) with no agent held.

Pure standard library; the launcher feeds it (:class:`zo_field.launch.launcher.Watch`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

#: Node processes from which a lockstep run waits for discovery to settle by default
#: (``zo-launch --settle auto``): beyond 100 participants discovery alone kept both cores
#: busy for tens of seconds after the first fork (``python -m bench.participants``,
#: ``bench.suite.LARGE_STARTUP``), while 61 agents as 63 processes held none in the
#: benches of 2026-12-24.
SETTLE_PROCESSES = 100
#: Seconds over which the processes must be quiet, and the cores they may use meanwhile:
#: an idle node process uses a few ms of CPU per second (its spin, its timers and, before
#: iteration 0, its status five times a second): the 9 of the default run 0.07 cores in
#: all, the 129 above 0.61.
SETTLE_WINDOW = 1.0
SETTLE_CORES = 0.8
#: Seconds after every node is ready after which the gate opens even if they are not quiet
#: (twice the 28 s of the start above).
SETTLE_MAX = 60.0


def cores_used(samples: Sequence[tuple[float, float]], now: float,
               window: float = SETTLE_WINDOW) -> float | None:
    """Cores used over the last ``window`` seconds, from ``samples`` of (monotonic s, CPU s
    of all the processes) in time order; None while they do not reach that far back."""
    older = [(t, c) for t, c in samples if t <= now - window]
    if not older:
        return None
    t0, c0 = older[-1]
    t1, c1 = samples[-1]
    return (c1 - c0) / (t1 - t0) if t1 > t0 else None


@dataclass
class Settle:
    """Whether to open the start gate, from the processes' CPU sampled since every node was
    ready (:meth:`sample`, then :meth:`due`)."""

    window: float = SETTLE_WINDOW
    cores: float = SETTLE_CORES
    longest: float = SETTLE_MAX
    #: When the hub said every node was ready (monotonic s), and the samples since:
    #: (time, CPU seconds the processes spent in the wait so far).
    since: float | None = None
    samples: list[tuple[float, float]] = field(default_factory=list)
    #: Each process's CPU seconds at its last sample, and what all spent in the wait.
    last: dict[int, float] = field(default_factory=dict)
    spent: float = 0.0

    def sample(self, now: float, cpu: dict[int, float]) -> None:
        """Each process's CPU seconds at ``now`` (pid → seconds); the first sample starts the
        wait. A process counts from its first sample, so one that ends, or a new one (a
        restart), neither adds nor takes away time it did not spend in the wait."""
        if self.since is None:
            self.since = now
        for pid, seconds in cpu.items():
            self.spent += max(0.0, seconds - self.last.get(pid, seconds))
            self.last[pid] = seconds
        self.samples.append((now, self.spent))
        # Keep what the window needs: the last sample at least a window old, and the rest.
        old = [i for i, (t, _) in enumerate(self.samples) if t <= now - self.window]
        if len(old) > 1:
            del self.samples[:old[-1]]

    def due(self, now: float) -> tuple[str, float] | None:
        """None while the gate stays shut; else why it opens (``quiet``: the processes used
        less than :attr:`cores` over the window; ``waited``: :attr:`longest` seconds have
        passed) and the cores they used over the last window."""
        if self.since is None:
            return None
        used = cores_used(self.samples, now, self.window)
        if used is not None and used < self.cores:
            return "quiet", used
        if now - self.since >= self.longest:
            return "waited", used if used is not None else float("nan")
        return None
