"""Real-time mode's timing: the scenario's ``realtime:`` section and the run it derives.

In real-time mode each agent steps on its own timer with the newest inputs it holds, and
the hub integrates ẋ = v on the wall clock (:mod:`zo_field.ros.physics`). The record is
still indexed by an integer: the hub's *sensor tick*, one every ``1 / sensor_rate``
seconds, at which it publishes every pose, range reading and ``/clock``. So a real-time run
is described by a derived scenario (:func:`realtime_document`) whose ``dt`` is the tick
period and whose ``iterations`` are the run's ticks; the field's drift, given per iteration
of the lockstep, is converted per tick at the lockstep's ``dt`` (kept as
``realtime.step_time``), so that both modes track the same path in seconds. Sensor faults
``from``/``to`` are converted the same way. The bag carries the derived scenario: reader,
report and ``zo-verify`` need nothing else.

Section (every key optional)::

    realtime:
      rate: 10.0            # Hz, each agent's timer (zo-launch --rate overrides)
      rates: [{agent: 3, rate: 5.0}]   # per-agent rates
      jitter: 0.1           # each period drawn uniformly in (1 ± jitter) / rate, seeded
      staleness: 0.5        # s: an input older than this is left out of a step
      sensor_rate: 20.0     # Hz: poses, range readings and /clock (one tick)
      physics_rate: 200.0   # Hz: integration steps, a whole multiple of sensor_rate
      command_timeout: 0.5  # s: a velocity without a newer command is zeroed
      input_delay: 0.0      # s: every input an agent hears is held back this long, and
      input_loss: 0.0       #   lost with this probability (seeded): an emulated network

An agent at rate r spreads each step u over max(step_time, 1/r) seconds (velocity
u / max(step_time, 1/r)): at r = 1/step_time it moves as in lockstep; faster, in smaller
steps; slower, never more than one step per update, so the step cap still holds.

``input_delay`` and ``input_loss`` emulate a network in the receiving agent, for
machines whose kernel has no ``tc netem`` (this project's CI: "Specified qdisc kind is
unknown"): a message counts as heard ``input_delay`` seconds after it arrives, or never.
The bag holds the messages as sent, and each step's telemetry the ticks it used, so
``zo-verify`` still recomputes every command.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any

#: Largest agent, sensor or physics rate accepted (Hz).
MAX_RATE = 1000.0


@dataclass(frozen=True)
class RealtimeSettings:
    """The ``realtime:`` section (see the module docstring)."""

    rate: float = 10.0
    rates: tuple[tuple[int, float], ...] = ()
    jitter: float = 0.0
    staleness: float = 0.5
    sensor_rate: float = 20.0
    physics_rate: float = 200.0
    command_timeout: float = 0.5
    input_delay: float = 0.0
    input_loss: float = 0.0
    #: Set in a real-time run's derived scenario: the lockstep's dt (None: not derived).
    step_time: float | None = None

    @property
    def tick_period(self) -> float:
        """Seconds per sensor tick."""
        return 1.0 / self.sensor_rate

    def rate_of(self, agent: int) -> float:
        """Agent ``agent``'s timer rate (Hz)."""
        return dict(self.rates).get(agent, self.rate)

    def step_period(self, agent: int, step_time: float) -> float:
        """Seconds one step of ``agent`` is spread over: max(step_time, 1 / rate)."""
        return max(step_time, 1.0 / self.rate_of(agent))

    @property
    def max_age_ticks(self) -> int:
        """``staleness`` in whole ticks (at least 1)."""
        return max(1, math.ceil(self.staleness * self.sensor_rate - 1e-9))


def realtime_document(doc: dict[str, Any], dt: float, settings: RealtimeSettings,
                      duration: float, rate: float | None = None) -> dict[str, Any]:
    """The derived scenario document of a real-time run of ``duration`` seconds.

    Args:
        doc: A document that parsed (``dt`` is its lockstep dt).
        dt: The lockstep's seconds per iteration.
        settings: Its parsed ``realtime:`` section.
        duration: Seconds to run.
        rate: Every agent's rate, overriding ``realtime.rate`` (None: keep).

    Raises:
        ValueError: Naming ``duration`` or ``rate`` when out of range, or a document that
            is already derived.
    """
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"--duration must be a number of seconds > 0, got {duration!r}")
    if rate is not None and not (math.isfinite(rate) and 0 < rate <= MAX_RATE):
        raise ValueError(f"--rate must be in (0, {MAX_RATE:g}] Hz, got {rate!r}")
    if settings.step_time is not None:
        raise ValueError("the scenario is already a real-time run's (realtime.step_time is "
                         "set); run it from the scenario it was derived from")
    period = settings.tick_period
    scale = period / dt
    out = copy.deepcopy(doc)
    out["dt"] = period
    out["iterations"] = max(1, math.ceil(duration / period - 1e-9))
    path = out["field"]["path"]
    path["speed"] = float(path.get("speed", 0.0)) * scale
    for fault in (out.get("sensors") or {}).get("faults") or []:
        fault["from"] = round(fault["from"] / scale)
        fault["to"] = max(fault["from"] + 1, round(fault["to"] / scale))
    section = dict(out.get("realtime") or {})
    section["step_time"] = dt
    if rate is not None:
        section["rate"] = rate
    out["realtime"] = section
    return out
