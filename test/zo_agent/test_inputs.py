"""The agent's input buffer without DDS: first wins, stale, bounded, beyond the run, overdue,
what is lacking."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from zo_agent.ros.inputs import InputBuffer, Refused

NB = [0, 2, 6]
ME = 1


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _fill(buf: InputBuffer, k: int, skip: tuple[int, ...] = ()) -> int | None:
    """Offer everything agent ME needs for iteration k except the neighbours in ``skip``;
    returns what the last offer returned."""
    ready = [buf.pose(ME, k, np.array([float(k), 0.0])), buf.measurement(ME, k, 1.0),
             buf.proximity(k, np.zeros((0, 2)))]
    for j in NB:
        if j not in skip:
            ready += [buf.pose(j, k, np.array([float(j), 1.0])), buf.measurement(j, k, float(j))]
    return next((r for r in reversed(ready) if r is not None), None)


def test_an_iteration_is_ready_once_every_input_is_heard() -> None:
    buf = InputBuffer(ME, NB, 2)
    assert _fill(buf, 0, skip=(6,)) is None
    assert buf.pose(6, 0, np.array([6.0, 1.0])) is None
    assert buf.measurement(6, 0, 6.0) == 0
    got = buf.take(0)
    assert got.y_nb.tolist() == [0.0, 2.0, 6.0]  # neighbour slots in the given order
    assert got.x_self is not None and got.x_self.tolist() == [0.0, 0.0]
    assert buf.last_done == 0 and not buf.pending


#: Every input agent ME needs for one iteration: (kind, source).
INPUTS = [("pose", ME), ("measurement", ME), ("proximity", ME),
          *((kind, j) for j in NB for kind in ("pose", "measurement"))]


@given(order=st.permutations(INPUTS), repeats=st.lists(st.sampled_from(INPUTS), max_size=8),
       at=st.integers(0, len(INPUTS)))
def test_complete_exactly_when_the_last_distinct_input_comes(
        order: list[tuple[str, int]], repeats: list[tuple[str, int]], at: int) -> None:
    """In any order, with duplicates of inputs already heard mixed in, the iteration is
    reported once, by the offer of its last missing input, and not before."""
    heard = order[:at]
    sequence = heard + [r for r in repeats if r in heard] + order[at:]
    buf = InputBuffer(ME, NB, 2)
    seen: set[tuple[str, int]] = set()
    for kind, j in sequence:
        if kind == "proximity":
            got = buf.proximity(0, np.zeros((0, 2)))
        elif kind == "pose":
            got = buf.pose(j, 0, np.array([float(j), 0.0]))
        else:
            got = buf.measurement(j, 0, float(j))
        new = (kind, j) not in seen
        seen.add((kind, j))
        assert got == (0 if new and len(seen) == len(INPUTS) else None)
        assert buf.pending[0].complete() == (len(seen) == len(INPUTS))


def test_first_wins_and_finished_iterations_are_ignored() -> None:
    buf = InputBuffer(ME, NB, 2)
    buf.measurement(2, 0, 5.0)
    buf.measurement(2, 0, 99.0)  # duplicate: the first one stays
    assert _fill(buf, 0) == 0
    assert buf.take(0).y_nb[1] == 5.0
    assert buf.pose(ME, 0, np.zeros(2)) is None  # iteration 0 is done
    assert not buf.pending


def test_a_later_complete_iteration_drops_the_older_ones() -> None:
    buf = InputBuffer(ME, NB, 2)
    _fill(buf, 3, skip=(0,))
    assert _fill(buf, 4) == 4
    buf.take(4)
    assert not buf.pending and buf.last_done == 4
    assert buf.measurement(0, 3, 1.0) is None  # 3 is stale now


def test_next_complete_finds_an_iteration_that_completed_while_another_waited() -> None:
    buf = InputBuffer(ME, NB, 2)
    _fill(buf, 5, skip=(2,))
    assert buf.next_complete() is None
    assert _fill(buf, 6) == 6
    buf.take(6)
    assert buf.next_complete() is None  # 5 went with 6


def test_stamps_beyond_the_run_are_refused_and_memory_is_bounded() -> None:
    buf = InputBuffer(ME, NB, 2, k_max=100, max_pending=4)
    with pytest.raises(Refused, match="iteration 101, beyond the run's 100"):
        buf.pose(ME, 101, np.zeros(2))
    for k in range(10):
        buf.measurement(0, k, 1.0)
    assert sorted(buf.pending) == [6, 7, 8, 9]  # the oldest went first


def test_overdue_names_the_silent_neighbours_after_the_timeout() -> None:
    clock = Clock()
    buf = InputBuffer(ME, NB, 2, clock=clock)
    _fill(buf, 0, skip=(2, 6))
    assert buf.overdue(0.5) is None  # not yet
    clock.t = 0.6
    assert buf.overdue(0.5) == (0, [2, 6])
    buf2 = InputBuffer(ME, NB, 2, clock=clock)
    buf2.pose(0, 0, np.zeros(2))  # own inputs missing: never overdue
    clock.t = 10.0
    assert buf2.overdue(0.5) is None


def test_lacking_says_what_the_oldest_iteration_still_needs() -> None:
    buf = InputBuffer(ME, NB, 2)
    assert buf.lacking() == "nothing heard"  # a node that is ready but hears nothing
    buf.pose(6, 0, np.array([6.0, 1.0]))
    buf.measurement(0, 0, 0.5)
    assert buf.lacking() == ("iteration 0 lacks own pose, own reading, range reading, "
                             "pose of agent 0, pose of agent 2, reading of agent 2, "
                             "reading of agent 6")
    _fill(buf, 1)  # a later iteration complete does not hide the older gap
    assert buf.lacking().startswith("iteration 0 lacks own pose")
    _fill(buf, 0)
    assert buf.lacking() == "iteration 0 lacks nothing"
