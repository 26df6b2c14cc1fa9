"""``bench.interleave``: systems that take turns on the cores. The turns are checked on
real processes (a stopped process makes no progress), the arithmetic on made-up turns."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from bench import interleave

# A process that appends the time to a file every 5 ms, and starts a child that does too.
_TICKER = """
import os, sys, time
if len(sys.argv) > 2:
    os.spawnl(os.P_NOWAIT, sys.executable, sys.executable, "-c", sys.argv[3], sys.argv[2])
with open(sys.argv[1], "a", buffering=1) as f:
    while True:
        f.write(f"{time.time():.6f}\\n")
        time.sleep(0.005)
"""


# A process that starts a ticker child 0.35 s after its own start, then only waits.
_LATE_PARENT = """
import os, sys, time
time.sleep(0.35)
os.spawnl(os.P_NOWAIT, sys.executable, sys.executable, "-c", sys.argv[2], sys.argv[1])
while True:
    time.sleep(1)
"""

def test_tree_lists_a_process_and_its_descendants(tmp_path: Path) -> None:
    parent = subprocess.Popen([sys.executable, "-c", _TICKER, str(tmp_path / "a"),
                               str(tmp_path / "b"), _TICKER])
    try:
        deadline = time.monotonic() + 10
        while not (tmp_path / "b").exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        pids = interleave.tree(parent.pid)
        assert pids[0] == parent.pid and len(pids) == 2
        assert interleave.tree(os.getpid())[:1] == [os.getpid()] and parent.pid in \
            interleave.tree(os.getpid())
    finally:
        for pid in interleave.tree(parent.pid)[::-1]:
            os.kill(pid, signal.SIGKILL)
        parent.wait()


def test_each_runner_progresses_only_in_its_own_turns(tmp_path: Path) -> None:
    """Two tickers (one with a child) take turns of 0.1 s for 1.2 s: every tick of each
    falls in one of its turns (allowing for the moment a signal takes), and each had
    turns; once they end, none is left stopped."""
    procs = {name: subprocess.Popen([sys.executable, "-c", _TICKER, str(tmp_path / name),
                                     *([str(tmp_path / "a_child"), _TICKER] if name == "a"
                                       else [])])
             for name in ("a", "b")}
    deadline = time.monotonic() + 10
    while not all((tmp_path / n).exists() for n in ("a", "a_child", "b")):
        assert time.monotonic() < deadline, "the tickers did not start"
        time.sleep(0.01)
    t_end = time.monotonic() + 1.2
    runners = [interleave.Runner(name, [p.pid], lambda: time.monotonic() > t_end)
               for name, p in procs.items()]
    try:
        interleave.take_turns(runners, turn=0.1)
        time.sleep(0.1)
        t_left = max(r.turns[-1][1] for r in runners)  # then all are resumed
        for name, runner in zip(procs, runners, strict=True):
            assert len(runner.turns) >= 3
            ticks = [float(t) for t in (tmp_path / name).read_text().split()]
            if name == "a":
                ticks += [float(t) for t in (tmp_path / "a_child").read_text().split()]
            first = runner.turns[0][0]
            inside = [t for t in ticks if first <= t <= t_left]
            assert inside, name
            stray = [t for t in inside
                     if not any(t0 - 0.02 <= t <= t1 + 0.02 for t0, t1 in runner.turns)]
            assert not stray, (name, stray[:5], runner.turns)
            assert max(ticks) > t_left  # resumed on leaving
    finally:
        for p in procs.values():
            for pid in interleave.tree(p.pid)[::-1]:
                os.kill(pid, signal.SIGKILL)
            p.wait()


def test_take_turns_refuses_a_turn_of_no_time() -> None:
    with pytest.raises(ValueError, match="got 0"):
        interleave.take_turns([], turn=0.0)


def test_rates_count_the_iterations_begun_in_each_turn_of_the_common_span() -> None:
    # a steps 100/s from t = 0 to 10, b 50/s from t = 1 to 12: the span is 1 to 10.
    starts = {"a": [i / 100 for i in range(1001)], "b": [1 + i / 50 for i in range(551)]}
    turns = {"a": [(0.0, 0.5), (2.0, 2.5), (9.0, 9.5), (9.8, 10.3)],
             "b": [(1.0, 1.5), (2.5, 3.0), (10.5, 11.0)]}
    rates = interleave.turn_rates(starts, turns)
    # a's first turn is before b began, its last runs past a's end; b's last, after it.
    assert rates["a"] == [interleave.Turn(50, 0.5), interleave.Turn(50, 0.5)]
    assert rates["b"] == [interleave.Turn(25, 0.5), interleave.Turn(25, 0.5)]
    assert interleave.cycle_ratios(rates, "a", "b") == [2.0, 2.0]
    assert interleave.pooled(rates["a"]) == 100.0
    with pytest.raises(ValueError, match="two iterations"):
        interleave.turn_rates({"a": [1.0], "b": [1.0, 2.0]}, turns)
    with pytest.raises(ValueError, match="no turn"):
        interleave.pooled([])


def test_a_cycle_with_a_turn_without_iterations_is_left_out() -> None:
    rates = {"a": [interleave.Turn(10, 0.25), interleave.Turn(0, 0.25)],
             "b": [interleave.Turn(20, 0.25), interleave.Turn(20, 0.25)]}
    assert interleave.cycle_ratios(rates, "a", "b") == [0.5]


def test_quartiles_and_summary() -> None:
    assert interleave.quartiles([0.8]) == (0.8, 0.8, 0.8)
    q1, med, q3 = interleave.quartiles([0.7, 0.8, 0.9, 1.0, 0.75])
    assert q1 < med == 0.8 < q3
    assert interleave.summary([0.8, 0.9]).startswith("0.85 (quartiles ")
    assert interleave.summary([0.8, 0.9]).endswith(", 2 cycles)")
    assert interleave.summary([]) == "— (no cycle)"
    with pytest.raises(ValueError, match="no cycle"):
        interleave.quartiles([])


def test_a_child_started_in_a_turn_is_stopped_with_its_parent(tmp_path: Path) -> None:
    """The processes are listed at each stop: a child its parent starts within a turn (here
    after 0.35 s, in one of the later turns) ticks only in its parent's turns."""
    late = subprocess.Popen([sys.executable, "-c", _LATE_PARENT, str(tmp_path / "child"),
                             _TICKER])
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    t_end = time.monotonic() + 1.5
    runners = [interleave.Runner("late", [late.pid], lambda: time.monotonic() > t_end),
               interleave.Runner("other", [other.pid], lambda: time.monotonic() > t_end)]
    try:
        interleave.take_turns(runners, turn=0.1)
        t_left = max(r.turns[-1][1] for r in runners)
        ticks = [float(t) for t in (tmp_path / "child").read_text().split()]
        inside = [t for t in ticks if t <= t_left]
        assert inside, "the child never ticked in the turns"
        stray = [t for t in inside
                 if not any(t0 - 0.02 <= t <= t1 + 0.02 for t0, t1 in runners[0].turns)]
        assert not stray, (stray[:5], runners[0].turns)
    finally:
        for p in (late, other):
            for pid in interleave.tree(p.pid)[::-1]:
                os.kill(pid, signal.SIGKILL)
            p.wait()
