"""When the launcher opens the hub's start gate (zo_field.launch.settle), pure."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from zo_field.launch.settle import Settle, cores_used


def test_cores_used_is_the_cpu_over_the_last_window() -> None:
    samples = [(0.0, 0.0), (0.5, 0.9), (1.0, 1.8), (1.5, 2.0)]
    assert cores_used(samples, 1.5, 1.0) == pytest.approx((2.0 - 0.9) / 1.0)
    assert cores_used(samples, 1.5, 1.5) == pytest.approx(2.0 / 1.5)
    assert cores_used(samples, 1.5, 2.0) is None  # the samples do not reach back that far
    assert cores_used([(1.0, 3.0)], 2.0, 1.0) is None  # one sample: no rate


def test_the_gate_stays_shut_while_busy_and_opens_once_quiet() -> None:
    s = Settle(window=1.0, cores=0.5, longest=60.0)
    assert s.due(0.0) is None  # nothing sampled: the hub has not said ready
    cpu = 0.0
    s.sample(0.0, {1: cpu})
    for i in range(1, 21):  # 5 s at 2 cores: discovery still going
        t = i * 0.25
        cpu += 0.5
        s.sample(t, {1: cpu})
        assert s.due(t) is None
    for i in range(1, 5):  # then 0.2 cores: quiet once a whole window of it has passed
        t = 5.0 + i * 0.25
        cpu += 0.05
        s.sample(t, {1: cpu})
        assert (s.due(t) is None) == (i < 4)
    why, used = s.due(6.0) or ("", math.nan)
    assert why == "quiet" and used == pytest.approx(0.2)


def test_the_gate_opens_after_the_longest_wait_even_if_never_quiet() -> None:
    s = Settle(window=1.0, cores=0.8, longest=10.0)
    cpu = 0.0
    for i in range(41):
        t = 2.0 + i * 0.25  # the wait starts at the first sample, t = 2
        s.sample(t, {1: cpu})
        cpu += 0.5
        got = s.due(t)
        if t < 12.0:
            assert got is None
        else:
            assert got is not None and got[0] == "waited" and got[1] == pytest.approx(2.0)


@given(rates=st.lists(st.floats(0.0, 4.0), min_size=1, max_size=80))
def test_the_samples_kept_are_few_and_give_the_rate_of_all(rates: list[float]) -> None:
    """However long the wait, the rate over the window is that of every sample taken."""
    s = Settle(window=1.0, cores=0.8, longest=1e9)
    cpu, t = 0.0, 0.0
    taken = [(t, cpu)]
    s.sample(t, {1: cpu})
    for r in rates:
        t += 0.25
        cpu += r * 0.25
        s.sample(t, {1: cpu})
        taken.append((t, cpu))
        assert len(s.samples) <= 6
        expected = cores_used(taken, t, 1.0)
        got = cores_used(s.samples, t, 1.0)
        assert (got is None) == (expected is None)
        if got is not None:
            assert got == pytest.approx(expected)


def test_a_process_that_ends_or_starts_in_the_wait_counts_only_what_it_spent_there() -> None:
    s = Settle(window=1.0, cores=0.5, longest=60.0)
    s.sample(0.0, {1: 100.0, 2: 50.0})
    s.sample(0.5, {1: 100.1, 2: 50.1})  # 0.4 cores
    s.sample(1.0, {1: 100.2, 3: 7.0})  # 2 ended, 3 (a restart) begins: its 7 s came before
    s.sample(1.5, {1: 100.3, 3: 7.1})
    assert s.samples[-1][1] == pytest.approx(0.5)
    assert cores_used(s.samples, 1.5, 1.0) == pytest.approx(0.3)
