"""Real-time mode's world (ẋ = v, held commands, timeouts) and timing, without DDS."""

from __future__ import annotations

import re

import numpy as np
import pytest
import yaml

from zo_field.ros.physics import Physics, Refused
from zo_field.world import scenario
from zo_field.world.timing import realtime_document


def _physics(timeout: float = 0.5) -> Physics:
    return Physics(np.zeros((2, 2)), physics_rate=100.0, steps_per_tick=5,
                   command_timeout=timeout, max_step=1.0, step_time=0.1)


def test_a_velocity_holds_and_is_integrated_exactly() -> None:
    p = _physics()
    p.command(0, 0, np.array([1.0, 0.0]))
    gone, ticks = p.advance(0.2)
    assert gone == [] and [k for k, _ in ticks] == [1, 2, 3, 4]
    np.testing.assert_allclose(p.x[0], [0.2, 0.0], atol=1e-12)
    np.testing.assert_allclose(ticks[0][1][0], [0.05, 0.0], atol=1e-12)  # tick 1's own x
    assert p.tick == 4


def test_a_silent_agent_is_zeroed_after_the_timeout_and_rejoins() -> None:
    p = _physics(timeout=0.1)
    p.command(0, 0, np.array([1.0, 0.0]))
    gone, _ = p.advance(0.5)
    assert gone == [(2, 0), (2, 1)]  # both silent for longer than 0.1 s, found at t = 0.11
    np.testing.assert_allclose(p.x[0], [0.11, 0.0], atol=1e-9)  # moved only until the timeout
    assert p.command(0, 3, np.array([0.0, 1.0])).rejoined
    assert not p.command(0, 4, np.array([0.0, 1.0])).rejoined
    assert p.held_seconds > 0


def test_a_late_advance_names_the_tick_each_timeout_fell_in_and_holds_from_the_next() -> None:
    """One advance over many ticks (the hub's timer late on a loaded host): an agent moves
    on its velocity until its own timeout, so it is found absent at the tick reached then,
    not at the tick the advance began from, and stands from the next tick on."""
    p = Physics(np.zeros((2, 2)), physics_rate=100.0, steps_per_tick=5, command_timeout=0.1,
                max_step=10.0, step_time=0.1)
    p.advance(0.05)  # tick 1
    p.command(1, 1, np.array([0.0, 1.0]))
    p.advance(0.1)  # tick 2
    p.command(0, 2, np.array([1.0, 0.0]))
    gone, ticks = p.advance(1.0)
    assert gone == [(3, 1), (4, 0)]  # heard at 0.05 and 0.1: silent from 0.16 and 0.21
    x = dict(ticks)
    for i, k_gone in ((1, 3), (0, 4)):
        assert not np.array_equal(x[k_gone + 1][i], x[k_gone][i])  # it moved until then
        for k in range(k_gone + 2, 21):
            np.testing.assert_array_equal(x[k][i], x[k_gone + 1][i])


def test_time_the_hub_did_not_run_does_not_count_towards_the_timeout() -> None:
    """The hub's timer came late (its process did not run): no agent could hear a tick, so
    that time is excused from every command timeout, but not from a velocity's hold."""
    p = _physics(timeout=0.1)
    p.command(0, 0, np.array([1.0, 0.0]))
    p.advance(0.05)
    p.excuse(0.3)
    gone, _ = p.advance(0.4)
    assert gone == []  # 0.4 s on the clock, 0.1 of it counted
    gone, _ = p.advance(0.5)
    assert gone == [(8, 0), (8, 1)]  # silent beyond 0.1 s from t = 0.41 (0.3 excused)
    with pytest.raises(ValueError, match=r"seconds excused must be a number ≥ 0, got -1\.0"):
        p.excuse(-1.0)
    held = Physics(np.zeros((1, 2)), physics_rate=100.0, steps_per_tick=5, command_timeout=1.0,
                   max_step=1.0, step_time=0.1, hold=[0.1])
    held.command(0, 0, np.array([2.0, 0.0]))
    held.excuse(0.5)
    held.advance(0.5)
    np.testing.assert_allclose(held.x[0], [0.2, 0.0], atol=1e-12)  # one step, as unexcused


def test_an_older_command_is_ignored_and_a_long_one_refused() -> None:
    p = _physics()
    p.command(0, 5, np.array([1.0, 0.0]))
    p.command(0, 4, np.array([-1.0, 0.0]))
    np.testing.assert_array_equal(p.v[0], [1.0, 0.0])
    with pytest.raises(Refused, match=r"steps \|v\| \* 0.1 s = 2"):
        p.command(1, 5, np.array([20.0, 0.0]))
    with pytest.raises(Refused):
        p.command(1, 5, np.array([np.nan, 0.0]))
    np.testing.assert_array_equal(p.v[1], [0.0, 0.0])


def test_refuses_settings_it_cannot_run() -> None:
    with pytest.raises(ValueError, match="physics_rate must be a number > 0, got 0"):
        Physics(np.zeros((1, 2)), 0.0, 1, 0.5, 1.0, 0.1)
    with pytest.raises(ValueError, match="steps_per_tick must be ≥ 1, got 0"):
        Physics(np.zeros((1, 2)), 10.0, 0, 0.5, 1.0, 0.1)


def _default() -> tuple[dict, scenario.Scenario]:
    doc = yaml.safe_load(scenario.builtin("default").read_text())
    return doc, scenario.parse(doc)


def test_the_derived_scenario_tracks_the_same_path_in_seconds() -> None:
    doc, sc = _default()
    doc["sensors"] = {"faults": [{"agent": 1, "kind": "nan", "from": 100, "to": 150}]}
    sc = scenario.parse(doc)
    rt = scenario.parse(realtime_document(doc, sc.dt, sc.realtime, 60.0, rate=25.0))
    assert rt.is_realtime_run and not sc.is_realtime_run
    assert rt.dt == pytest.approx(0.05) and rt.iterations == 1200
    assert rt.realtime.step_time == sc.dt and rt.realtime.rate == 25.0
    for seconds in (0.0, 7.3, 42.0):  # the minimiser at the same second in both
        np.testing.assert_allclose(rt.field.minimiser(seconds / rt.dt),
                                   sc.field.minimiser(seconds / sc.dt), atol=1e-9)
    fault = rt.sensors.faults[0]
    assert (fault.start, fault.stop) == (200, 300)  # 10–15 s in ticks
    np.testing.assert_array_equal(rt.initial, sc.initial)


def test_a_step_is_spread_over_at_least_the_lockstep_dt() -> None:
    _, sc = _default()
    rt = sc.realtime
    assert rt.step_period(0, 0.1) == 0.1  # 10 Hz: as in lockstep
    fast = scenario.parse({**_default()[0], "realtime": {"rate": 50.0,
                                                        "rates": [{"agent": 2, "rate": 5.0}]}})
    assert fast.realtime.step_period(0, 0.1) == 0.1 and fast.realtime.step_period(2, 0.1) == 0.2


@pytest.mark.parametrize(("section", "message"), [
    ({"rate": 0}, "scenario key 'realtime.rate' must be a rate in (0, 1000] Hz, got 0"),
    ({"physics_rate": 30}, "scenario key 'realtime.physics_rate' must be a whole multiple"),
    ({"jitter": 0.9}, "scenario key 'realtime.jitter' must be in [0, 0.5], got 0.9"),
    ({"rates": [{"agent": 9, "rate": 5}]}, "scenario key 'realtime.rates[0].agent' must be "
                                           "an agent in 0..6, got 9"),
    ({"bogus": 1}, "unknown scenario key 'realtime.bogus'"),
])
def test_bad_realtime_sections_are_refused_naming_the_key(section, message) -> None:
    doc, _ = _default()
    with pytest.raises(scenario.ScenarioError, match=re.escape(message)):
        scenario.parse({**doc, "realtime": section})


@pytest.mark.parametrize(("duration", "rate", "message"), [
    (0.0, None, "--duration must be a number of seconds > 0, got 0.0"),
    (10.0, -1.0, "--rate must be in (0, 1000] Hz, got -1.0"),
])
def test_bad_durations_and_rates_are_refused(duration, rate, message) -> None:
    doc, sc = _default()
    with pytest.raises(ValueError, match=re.escape(message)):
        realtime_document(doc, sc.dt, sc.realtime, duration, rate)


def test_a_derived_scenario_is_not_derived_again() -> None:
    doc, sc = _default()
    derived = realtime_document(doc, sc.dt, sc.realtime, 5.0)
    rt = scenario.parse(derived)
    with pytest.raises(ValueError, match="already a real-time run's"):
        realtime_document(derived, rt.dt, rt.realtime, 5.0)


def test_a_command_moves_the_agent_by_one_step_at_most() -> None:
    p = Physics(np.zeros((1, 2)), physics_rate=100.0, steps_per_tick=5, command_timeout=1.0,
                max_step=1.0, step_time=0.1, hold=[0.1])
    p.command(0, 0, np.array([2.0, 0.0]))  # u = 0.2 over 0.1 s
    gone, _ = p.advance(0.5)  # no new command: it holds 0.1 s, then the agent stands
    assert gone == []
    np.testing.assert_allclose(p.x[0], [0.2, 0.0], atol=1e-12)
