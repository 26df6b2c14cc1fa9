"""The lockstep without DDS: who is waited for, who is held, what is refused."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from zo_field.ros.lockstep import Lockstep, Refused

N = 3


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def clock() -> Clock:
    return Clock()


@pytest.fixture
def step(clock: Clock) -> Lockstep:
    s = Lockstep(np.zeros((N, 2)), iterations=3, max_step=1.0, clock=clock)
    s.begin(0)
    return s


def _all(step: Lockstep, k: int, u: tuple[float, float] = (0.1, 0.0),
         skip: tuple[int, ...] = ()) -> bool:
    done = False
    for i in range(N):
        if i not in skip:
            done = step.offer(i, k, np.array(u)).complete
    return done


def test_every_command_heard_completes_the_iteration_and_integrates(step: Lockstep) -> None:
    assert not step.offer(0, 0, np.array([0.1, 0.0])).complete
    assert not step.offer(0, 0, np.array([0.5, 0.0])).complete  # duplicate: ignored
    assert not step.offer(1, 1, np.array([0.5, 0.0])).complete  # early: ignored
    assert step.offer(1, 0, np.array([0.1, 0.0])).complete is False
    assert step.offer(2, 0, np.array([0.1, 0.0])).complete
    assert step.advance() == 1
    np.testing.assert_allclose(step.x, [[0.1, 0.0]] * N)
    step.begin(1)
    assert not step.have.any()


@pytest.mark.parametrize("u", [[math.nan, 0.0], [math.inf, 0.0], [1.5, 0.0]])
def test_bad_commands_are_refused_and_not_heard(step: Lockstep, u: list[float]) -> None:
    with pytest.raises(Refused, match="command of agent 1 has"):
        step.offer(1, 0, np.array(u))
    assert not step.have[1]
    assert not _all(step, 0, skip=(1,))
    assert step.offer(1, 0, np.array([0.0, 0.2])).complete


def test_silent_agents_are_held_then_rejoin(step: Lockstep, clock: Clock) -> None:
    _all(step, 0, skip=(2,))
    assert step.overdue(1.0) is None  # not waited long enough
    clock.t = 1.5
    assert step.overdue(1.0) == [2]
    assert step.absent == {2}
    step.advance()
    assert step.held == 1 and step.x[2].tolist() == [0.0, 0.0]
    step.begin(1)
    assert _all(step, 1, skip=(2,))  # the absent agent is not waited for
    step.advance()
    step.begin(2)
    assert step.offer(2, 1, np.array([0.1, 0.0])).rejoined  # late, but alive again
    assert not _all(step, 2, skip=(2,))  # now it is waited for again
    assert step.offer(2, 2, np.array([0.1, 0.0])).complete


def test_the_run_is_final_after_the_last_iteration(step: Lockstep) -> None:
    for k in range(3):
        _all(step, k)
        step.begin(step.advance())
    assert step.final and step.k == 3
    assert not step.offer(0, 3, np.array([0.1, 0.0])).complete
    assert step.overdue(0.0) is None


@given(events=st.lists(st.tuples(st.sampled_from(["cmd", "old", "timeout", "advance"]),
                                 st.integers(0, 5)), max_size=60))
def test_complete_is_every_agent_heard_or_absent(events: list[tuple[str, int]]) -> None:
    """Whatever the mix of commands, stale commands, timeouts and advances, the offer that
    hears an agent anew says complete exactly when every agent is now heard in this
    iteration or absent (and no other offer says it)."""
    clock = Clock()
    n = 6
    s = Lockstep(np.zeros((n, 2)), iterations=10**6, max_step=1.0, clock=clock)
    s.begin(0)
    for kind, i in events:
        if kind == "timeout":
            clock.t += 10.0
            s.overdue(1.0)
        elif kind == "advance":
            s.begin(s.advance())
        else:
            k = s.k if kind == "cmd" else s.k - 1
            new = kind == "cmd" and not s.have[i]
            got = s.offer(i, k, np.zeros(2))
            assert got.complete == (new and all(s.have[j] or j in s.absent for j in range(n)))


def test_spared_agents_are_waited_for_past_the_timeout() -> None:
    t = [0.0]
    step = Lockstep(np.zeros((4, 2)), 10, 1.0, clock=lambda: t[0])
    step.begin(0)
    assert step.offer(0, 0, np.zeros(2)).complete is False
    t[0] = 2.0
    assert step.overdue(1.0, spared={2}) == [1, 3]
    assert not step.complete and step.unheard() == [2]
    assert step.overdue(1.0, spared={2}) == []  # still waiting for 2
    assert step.offer(2, 0, np.zeros(2)).complete
    assert step.complete and step.unheard() == []
