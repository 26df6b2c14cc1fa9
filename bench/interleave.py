"""Graphs that run at once and take turns on the cores, so that each sees the host's speed
of the same seconds: goal 1's ratios with the host's noise taken out.

On this shared host the speed changes by up to 2x within seconds (the fixed loop of
:func:`bench.suite.host_speed` took 0.18 s in one second and 0.39 s in the next), so two
runs taken one after the other compare two hosts: the bench's rounds of the default
lockstep over its graph alone ran from 0.61 to 1.27. Here the systems (the default lockstep
under ``zo-launch``, its graph alone and its graph with the essential work,
:mod:`bench.skeleton`) start together, each on its own ``ROS_DOMAIN_ID``, and
:func:`take_turns` lets one run for a turn of :data:`TURN` seconds while the others are
stopped (``SIGSTOP`` to every process of their trees, ``SIGCONT`` at their turn). Each
iteration's start is known afterwards (the lockstep's ``/clock`` in its bag, the graph
hub's ``--times``), so :func:`turn_rates` counts the iterations each begun in its own turns
of the span in which all were stepping, and :func:`cycle_ratios` compares the turns of one
cycle, a fraction of a second apart.

A turn is short on purpose: a stopped system's Fast DDS watchdog of shared-memory
listeners (``SharedMemGlobal::Port::Watchdog``, every ``healthy_check_timeout_ms``, 1 s)
takes a listener whose state has not changed between two of its checks for a blocked one,
and with three systems a system is stopped for two turns. Measured here (2026-12-24): with
turns of 0.5 s (stopped 1 s) one lockstep of three runs lost its field at iteration 934
(the hub held every agent, as after a stall); with turns of 0.25 s, none of five.
"""

from __future__ import annotations

import os
import signal
import statistics
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

#: Seconds of one system's turn.
TURN = 0.25


def tree(pid: int, proc: Path = Path("/proc")) -> list[int]:
    """``pid`` and every process descended from it (from ``/proc/*/stat``), parents
    before children."""
    children: dict[int, list[int]] = {}
    for entry in proc.iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):  # gone meanwhile
            continue
        children.setdefault(ppid, []).append(int(entry.name))
    out, todo = [], [pid]
    while todo:
        p = todo.pop(0)
        out.append(p)
        todo += children.get(p, [])
    return out


@dataclass
class Runner:
    """One system that takes turns: the roots of its process trees, and whether it ended."""

    name: str
    roots: list[int]
    ended: Callable[[], bool]
    #: (start, end) of each turn it had, wall-clock seconds (``time.time()``).
    turns: list[tuple[float, float]] = field(default_factory=list)
    #: Its processes as listed at its last stop (None: not stopped yet).
    _pids: list[int] | None = field(default=None, repr=False)

    def _listed(self) -> list[int]:
        return [p for root in self.roots for p in tree(root)]

    def stop(self) -> None:
        """SIGSTOP to every process of its trees, parents first (a stopped parent starts
        no more children). The processes known from the last stop are stopped at once;
        the trees are listed afterwards, so that a child started in the turn is stopped
        too and the next resume needs no listing."""
        known = self._pids if self._pids is not None else self._listed()
        _signal(known, signal.SIGSTOP)
        self._pids = self._listed()
        _signal([p for p in self._pids if p not in known], signal.SIGSTOP)

    def resume(self) -> None:
        """SIGCONT to every process of its trees, children first."""
        _signal((self._pids if self._pids is not None else self._listed())[::-1],
                signal.SIGCONT)


def _signal(pids: Sequence[int], sig: int) -> None:
    for pid in pids:
        try:
            os.kill(pid, sig)
        except ProcessLookupError:  # ended meanwhile
            pass


def take_turns(runners: Sequence[Runner], turn: float = TURN,
               timeout: float = 600.0) -> None:
    """Stop every runner, then give each in turn ``turn`` seconds, until all have ended
    (or ``timeout`` seconds have passed); every runner is resumed on leaving."""
    if turn <= 0:
        raise ValueError(f"turn must be > 0 s, got {turn}")
    deadline = time.monotonic() + timeout
    try:
        for r in runners:
            r.stop()
        while time.monotonic() < deadline:
            waiting = [r for r in runners if not r.ended()]
            if not waiting:
                return
            for r in waiting:
                r.resume()
                t0 = time.time()
                time.sleep(turn)
                r.turns.append((t0, time.time()))
                r.stop()
    finally:
        for r in runners:
            r.resume()


@dataclass(frozen=True)
class Turn:
    """The iterations a system began in one of its turns, and the turn's seconds."""

    iterations: int
    seconds: float

    @property
    def rate(self) -> float:
        return self.iterations / self.seconds


def turn_rates(starts: Mapping[str, Sequence[float]],
               turns: Mapping[str, Sequence[tuple[float, float]]]) -> dict[str, list[Turn]]:
    """For each system, its turns that lie wholly in the span in which every system was
    stepping (from the latest first iteration to the earliest last one), with the
    iterations it began in each (``starts``: each iteration's start, wall-clock seconds)."""
    if not starts or any(len(s) < 2 for s in starts.values()):
        raise ValueError(f"every system needs two iterations or more, got "
                         f"{ {k: len(v) for k, v in starts.items()} }")
    lo = max(min(s) for s in starts.values())
    hi = min(max(s) for s in starts.values())
    return {name: [Turn(sum(t0 <= t < t1 for t in starts[name]), t1 - t0)
                   for t0, t1 in turns[name] if lo <= t0 and t1 <= hi]
            for name in starts}


def cycle_ratios(rates: Mapping[str, Sequence[Turn]], a: str, b: str) -> list[float]:
    """The rate of ``a`` over that of ``b`` in each cycle of turns (their i-th turns of the
    common span, taken one right after the other), cycles in which either began no
    iteration left out."""
    return [x.rate / y.rate for x, y in zip(rates[a], rates[b], strict=False)
            if x.iterations and y.iterations]


def pooled(turns: Sequence[Turn]) -> float:
    """Iterations per second over all of ``turns``."""
    seconds = sum(t.seconds for t in turns)
    if seconds <= 0:
        raise ValueError("no turn in the span in which every system was stepping")
    return sum(t.iterations for t in turns) / seconds


def quartiles(ratios: Sequence[float]) -> tuple[float, float, float]:
    """(first quartile, median, third quartile) of ``ratios`` (the three alike for one)."""
    if not ratios:
        raise ValueError("no cycle of turns to take quartiles of")
    if len(ratios) == 1:
        return ratios[0], ratios[0], ratios[0]
    q1, q2, q3 = statistics.quantiles(ratios, n=4)
    return q1, q2, q3  # q2 is the median


def summary(ratios: Sequence[float]) -> str:
    """``0.80 (quartiles 0.76-0.85, 30 cycles)``."""
    if not ratios:
        return "— (no cycle)"
    q1, med, q3 = quartiles(ratios)
    return f"{med:.2f} (quartiles {q1:.2f}-{q3:.2f}, {len(ratios)} cycles)"
