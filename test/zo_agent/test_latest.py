"""The real-time agent's newest-inputs store, without DDS."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zo_agent.ros.latest import MAX_PENDING, NO_STAMP, EmulatedNetwork, LatestInputs


def _store(max_age: int = 4) -> LatestInputs:
    return LatestInputs(0, [1, 2], 2, max_age)


def _feed(s: LatestInputs, j: int, k: int, y: float | None = None) -> None:
    s.pose(j, k, np.array([float(j), float(k)]))
    s.measurement(j, k, float(10 * j + k) if y is None else y)


def test_no_step_without_own_pair_and_range_reading() -> None:
    s = _store()
    assert s.snapshot() is None
    _feed(s, 0, 3)
    assert s.snapshot() is None  # no range reading yet
    s.proximity(3, np.zeros((0, 2)))
    got = s.snapshot()
    assert got is not None and got.tick == 3 and got.stamp_self == 3
    assert got.stamp_nb == (NO_STAMP, NO_STAMP) and np.isnan(got.x_nb).all()


def test_a_pose_counts_only_with_the_reading_of_its_own_tick() -> None:
    s = _store()
    s.proximity(5, np.zeros((0, 2)))
    s.pose(0, 5, np.array([1.0, 1.0]))
    s.measurement(0, 4, 7.0)  # another tick's reading: no pair
    assert s.snapshot() is None
    s.measurement(0, 5, 9.0)
    got = s.snapshot()
    assert got is not None and got.y_self == 9.0
    np.testing.assert_array_equal(got.x_self, [1.0, 1.0])


def test_the_newest_pair_wins_and_an_older_one_is_ignored() -> None:
    s = _store()
    s.proximity(9, np.zeros((0, 2)))
    _feed(s, 0, 9)
    _feed(s, 1, 8)
    _feed(s, 1, 6)  # arrives late: older than what is held
    got = s.snapshot()
    assert got is not None and got.stamp_nb[0] == 8 and got.y_nb[0] == 18.0


def test_stale_neighbours_are_left_out_and_a_stale_self_stops_the_step() -> None:
    s = _store(max_age=2)
    _feed(s, 0, 10)
    s.proximity(10, np.zeros((0, 2)))
    _feed(s, 1, 8)   # age 2: fresh
    _feed(s, 2, 7)   # age 3: stale
    got = s.snapshot()
    assert got is not None and got.stamp_nb == (8, NO_STAMP)
    assert np.isnan(got.x_nb[1]).all() and np.isnan(got.y_nb[1])
    _feed(s, 1, 13)  # time moves on: the own pair of tick 10 is now stale
    assert s.snapshot() is None


def test_a_no_reading_pairs_and_reaches_the_step_as_nan() -> None:
    s = _store()
    s.proximity(2, np.zeros((0, 2)))
    _feed(s, 0, 2, y=float("nan"))
    got = s.snapshot()
    assert got is not None and np.isnan(got.y_self)


def test_refuses_a_negative_staleness() -> None:
    with pytest.raises(ValueError, match="max_age must be ≥ 0 ticks, got -1"):
        LatestInputs(0, [1], 2, -1)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([0, 1, 2]), st.integers(0, 200),
                          st.booleans()), max_size=200))
def test_held_poses_stay_bounded_and_every_pair_is_consistent(events) -> None:
    """Whatever the order, each source holds at most MAX_PENDING unpaired poses and
    readings, and a snapshot's values are those of the ticks it names."""
    s = _store(max_age=1000)
    s.proximity(0, np.zeros((0, 2)))
    for j, k, is_pose in events:
        if is_pose:
            s.pose(j, k, np.array([float(j), float(k)]))
        else:
            s.measurement(j, k, float(10 * j + k))
    for j in (0, 1, 2):
        assert len(s._poses[j]) <= MAX_PENDING and len(s._readings[j]) <= MAX_PENDING
    got = s.snapshot()
    if got is None:
        return
    assert got.x_self[1] == got.stamp_self and got.y_self == got.stamp_self
    for slot, j in enumerate((1, 2)):
        if got.stamp_nb[slot] != NO_STAMP:
            assert got.x_nb[slot, 1] == got.stamp_nb[slot]
            assert got.y_nb[slot] == 10 * j + got.stamp_nb[slot]


def test_the_emulated_network_holds_each_message_for_its_delay() -> None:
    now = [0.0]
    net = EmulatedNetwork(0.2, 0.0, 1, clock=lambda: now[0])
    got: list[int] = []
    net.send(got.append, 1)
    now[0] = 0.1
    net.send(got.append, 2)
    net.deliver()
    assert got == []
    now[0] = 0.2
    net.deliver()
    assert got == [1]
    now[0] = 0.35
    net.deliver()
    assert got == [1, 2]


def test_the_emulated_network_loses_the_seeded_fraction() -> None:
    def lost(seed: int) -> list[int]:
        net = EmulatedNetwork(0.0, 0.2, seed)
        got: list[int] = []
        for m in range(5000):
            net.send(got.append, m)
        return sorted(set(range(5000)) - set(got))

    a = lost(7)
    assert a == lost(7)  # seeded: the same messages every time
    assert 0.17 < len(a) / 5000 < 0.23
    assert EmulatedNetwork(0.0, 0.0, 7).lost == 0
