"""Real-time mode's world, without ROS: ẋ_i = v_i on a clock, v_i held until replaced.

The real-time hub wires it to its topics: it offers each decoded command
(:meth:`Physics.command`), integrates on its timer (:meth:`Physics.advance`) and publishes
the positions of every sensor tick that integration crossed (a late timer crosses several,
each with the positions of its own time).

Rules: integration runs in fixed steps of ``1 / physics_rate`` seconds; a velocity holds
until the agent's next command replaces it, for at most the agent's ``hold`` seconds (the
time its step is spread over, so one command moves it by its step at most), and when no
command has come for ``command_timeout`` seconds the agent is *absent*, held in place, until
it is heard again; time the hub itself did not run is not counted (:meth:`Physics.excuse`).
A command older than the agent's last (by stamp) is ignored; one that
is not finite or whose step ‖v‖ · ``step_time`` exceeds ``max_step`` is refused and
changes nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


class Refused(ValueError):
    """A command that does not count as heard (its text says why)."""


@dataclass(frozen=True)
class Heard:
    """What one command did: ``rejoined`` (its agent was absent)."""

    rejoined: bool = False


class Physics:
    """See the module docstring.

    Args:
        x0: Initial positions, (n, d).
        physics_rate: Integration steps per second.
        steps_per_tick: Integration steps per sensor tick.
        command_timeout: Seconds a velocity holds without a new command.
        max_step: Longest accepted step ‖v‖ · step_time.
        step_time: Seconds one step of the algorithm is spread over at most (the lockstep's
            dt), for the ``max_step`` check.
        hold: Per agent, the longest a velocity holds (None: until replaced).
    """

    def __init__(self, x0: npt.ArrayLike, physics_rate: float, steps_per_tick: int,
                 command_timeout: float, max_step: float, step_time: float,
                 hold: npt.ArrayLike | None = None) -> None:
        for name, value in (("physics_rate", physics_rate),
                            ("command_timeout", command_timeout), ("step_time", step_time)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a number > 0, got {value!r}")
        if steps_per_tick < 1:
            raise ValueError(f"steps_per_tick must be ≥ 1, got {steps_per_tick!r}")
        self.steps_per_tick = steps_per_tick
        self.steps = 0
        self.x: FloatArray = np.array(x0, dtype=np.float64)
        self.n, self.d = self.x.shape
        self.h = 1.0 / physics_rate
        self.command_timeout = command_timeout
        self.max_step = max_step
        self.step_time = step_time
        self.v = np.zeros((self.n, self.d))
        self.hold = (np.full(self.n, math.inf) if hold is None
                     else np.asarray(hold, dtype=np.float64).reshape(self.n))
        #: Per agent: when its last command came (seconds on the physics clock; the start
        #: counts as one, so every agent has ``command_timeout`` for its first).
        self.heard_at = np.zeros(self.n)
        #: Per agent: when its command timeout counts from: its last command, moved later by
        #: the time the hub itself did not run (:meth:`excuse`).
        self.waited_from = np.zeros(self.n)
        self.last_stamp = np.full(self.n, -1, dtype=np.int64)
        self.absent: set[int] = set()
        #: Physics time, seconds since the start.
        self.t = 0.0
        #: Agent-seconds held in place after a timeout.
        self.held_seconds = 0.0

    def command(self, i: int, k: int, v: FloatArray) -> Heard:
        """Agent i's velocity v, stamped tick k, heard now.

        Raises:
            Refused: If v is not finite or its step is longer than ``max_step``.
        """
        step = float(np.linalg.norm(v)) * self.step_time
        if not (math.isfinite(step) and step <= self.max_step):
            raise Refused(f"tick {k}: command of agent {i} steps |v| * {self.step_time:g} s = "
                          f"{step:.6g} (max {self.max_step:.6g})")
        if k < self.last_stamp[i]:
            return Heard()  # older than what it already said
        rejoined = i in self.absent
        self.absent.discard(i)
        self.last_stamp[i] = k
        self.v[i] = v
        self.heard_at[i] = self.waited_from[i] = self.t
        return Heard(rejoined)

    def excuse(self, seconds: float) -> None:
        """The hub's process did not run for ``seconds`` (its timer came that late): no
        agent could hear a tick meanwhile, so that time does not count towards anyone's
        command timeout. The velocities still hold for their ``hold`` only.

        Raises:
            ValueError: If ``seconds`` is not a number ≥ 0.
        """
        if not (math.isfinite(seconds) and seconds >= 0.0):
            raise ValueError(f"seconds excused must be a number ≥ 0, got {seconds!r}")
        self.waited_from += seconds

    @property
    def tick(self) -> int:
        """The last sensor tick reached (tick 0 is the start)."""
        return self.steps // self.steps_per_tick

    def advance(self, until: float) -> tuple[list[tuple[int, int]], list[tuple[int, FloatArray]]]:
        """Integrate up to physics time ``until`` (whole steps).

        Returns:
            The agents that became absent on the way, each as (tick, agent): the last tick
            reached when its timeout fell, so its positions from the next tick on are held
            (a late timer crosses several ticks, and the agent moves until its own timeout
            within them); and each tick crossed with its positions.
        """
        gone: list[tuple[int, int]] = []
        ticks: list[tuple[int, FloatArray]] = []
        while self.t + self.h <= until + 1e-12:
            silent = self.t - self.waited_from > self.command_timeout
            for i in np.flatnonzero(silent):
                if int(i) not in self.absent:
                    self.absent.add(int(i))
                    gone.append((self.tick, int(i)))
            self.v[silent | (self.t - self.heard_at >= self.hold - 1e-12)] = 0.0
            self.held_seconds += self.h * int(np.count_nonzero(silent))
            self.x = self.x + self.v * self.h
            self.steps += 1
            self.t = self.steps * self.h
            if self.steps % self.steps_per_tick == 0:
                ticks.append((self.tick, self.x))
        return gone, ticks
