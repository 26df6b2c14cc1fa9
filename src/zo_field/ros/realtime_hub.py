"""The real-time hub: the hub's topics and recording, with ẋ = v on the wall clock.

``zo-launch --mode realtime`` starts this instead of :mod:`zo_field.ros.hub`. Nobody waits
for anybody: :class:`zo_field.ros.physics.Physics` integrates each agent's last velocity at
``realtime.physics_rate`` on the steady clock, and at every sensor tick (``realtime.
sensor_rate``) the hub publishes every pose, range reading, ``/clock`` (= tick · period) and
the markers, stamped with the tick, as the lockstep hub does with its iterations. The field
node answers each pose as it comes; each agent steps on its own timer
(:mod:`zo_agent.ros.realtime`).

A command is the agent's velocity (``linear``), held until its next one, for at most the
agent's step period max(step_time, 1 / rate) (so it moves the agent by one step at most);
after ``realtime.command_timeout`` seconds without a command the agent is reported absent
on ``/diagnostics`` as in lockstep ("tick k: no command from agents [...]", k the last tick
reached when its timeout fell, so it stands from tick k + 1 on) and "back" when it is heard
again. Time the hub itself did not run (its timer later than a tick: a loaded host) does not
count towards that timeout, since no agent could hear a tick meanwhile; when it reaches the
timeout the hub says so ("tick k: the hub ran S s late ..."). A command stamped with a
tick not yet published, not finite, or whose step ‖v‖ · step_time exceeds ``max_step`` is
refused. The run ends after its last tick
(``--duration``), as the lockstep ends after its last iteration.

Parameters: the lockstep hub's (``command_timeout`` is the real-time one here).
"""

from __future__ import annotations

import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter

from zo_field.ros.hub import HubNode
from zo_field.ros.hub import main as hub_main
from zo_field.ros.physics import Physics
from zo_field.ros.physics import Refused as PhysicsRefused
from zo_msgs_py import convert, runtime, topics


class RealtimeHub(HubNode):
    """See the module docstring. The inherited lockstep object only counts ticks here
    (``lockstep.k`` is the tick last published)."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__(**kwargs)
        sc = self.scenario
        rt = sc.realtime
        if rt.step_time is None:
            raise ValueError("the real-time hub needs a real-time run's scenario (made by "
                             "zo-launch --mode realtime: realtime.step_time is not set)")
        self.physics = Physics(sc.initial, rt.physics_rate,
                               round(rt.physics_rate / rt.sensor_rate),
                               float(self.get_parameter("command_timeout").value),
                               self.lockstep.max_step, rt.step_time,
                               [rt.step_period(i, rt.step_time) for i in range(sc.n)])
        self.physics_timer = runtime.steady_timer(self, 1.0 / rt.physics_rate,
                                                  self.on_physics)

    def on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        result = super().on_set_parameters(params)
        if result.successful:
            for p in params:
                if p.name == "command_timeout" and hasattr(self, "physics"):
                    self.physics.command_timeout = float(p.value)
        return result

    def held(self) -> int:
        """Agent-ticks held in place after a timeout so far."""
        return round(self.physics.held_seconds * self.scenario.realtime.sensor_rate)

    def positions(self) -> np.ndarray:
        return self.physics.x

    def publish_iteration(self, k: int, final: bool = False) -> None:
        self.publish_state(k, self.physics.x, final)
        self.lockstep.begin(k)

    def check_silent(self, now: float) -> None:
        """Nothing to wait for: :meth:`on_physics` finds the silent agents."""

    def on_physics(self) -> None:
        """Integrate up to now; publish every tick crossed, the last one final."""
        if self.lockstep.k < 0 or self.finished or self.draining_since is not None:
            return
        now = time.monotonic() - self.t_start
        # Late by more than a tick: the hub's process did not run (a loaded host, a stop).
        # Nobody heard a tick meanwhile, so the agents' silence then is not theirs.
        late = now - self.physics.t - 1.0 / self.scenario.realtime.sensor_rate
        if late > 0.0:
            self.physics.excuse(late)
            if late >= self.physics.command_timeout:
                k = self.lockstep.k
                self.report(DiagnosticStatus.WARN,
                            f"tick {k}: the hub ran {late:.2f} s late (its process did not "
                            f"run); that time does not count towards the agents' command "
                            f"timeout", {"iteration": str(k), "seconds": f"{late:.3f}",
                                         "event": "hub_late"})
        gone, ticks = self.physics.advance(now)
        for k, x in ticks:
            self.report_absent([g for g in gone if g[0] < k])
            gone = [g for g in gone if g[0] >= k]
            final = k >= self.iterations
            self.publish_state(k, x, final)
            self.lockstep.begin(k)
            if final:
                self.report_refusals()
                self.draining_since = time.monotonic()
                return
        self.report_absent(gone)

    def report_absent(self, gone: list[tuple[int, int]]) -> None:
        """Say on /diagnostics which agents timed out, each group with the last tick reached
        when its timeout fell (held in place from the next tick on), before that next tick
        is published."""
        timeout = self.physics.command_timeout
        for k in sorted({k for k, _ in gone}):
            agents = [i for t, i in gone if t == k]
            self.report(DiagnosticStatus.WARN,
                        f"tick {k}: no command from agents {agents} within {timeout:g} s; "
                        f"held in place until they are heard again",
                        {"iteration": str(k), "agents": ",".join(map(str, agents)),
                         "event": "absent"})

    def on_command(self, i: int, data: bytes, _t: int) -> None:
        if self.lockstep.k < 0 or self.finished or self.draining_since is not None:
            return
        try:
            # dt = 1: the velocity itself (linear), not a displacement.
            k, v = convert.decode_command(data, self.d, 1.0, self.dt_ns)
            if k > self.lockstep.k:
                raise PhysicsRefused(f"tick {k}: command of agent {i} for a tick not yet "
                                     f"published (the last is {self.lockstep.k})")
            got = self.physics.command(i, k, v)
        except (convert.ConversionError, PhysicsRefused) as exc:
            self.refuse(f"command on {topics.command(i)}: {exc}")
            return
        if got.rejoined:
            self.report(DiagnosticStatus.WARN, f"agent {i} is back at tick {k}",
                        {"iteration": str(k), "agent": str(i), "event": "rejoined"})

    def drained(self) -> bool:
        """Whether the bag holds the field's answer to every tick's poses."""
        counts = self.recorded()
        final = self.iterations + 1
        return (all(counts[topics.measurement(i)] >= final for i in range(self.n))
                and counts[topics.FIELD_MINIMISER] >= final)

    def bag_facts(self, iterations: int, **extra: str) -> dict[str, str]:
        rt = self.scenario.realtime
        return super().bag_facts(iterations, mode="realtime",
                                 held_seconds=f"{self.physics.held_seconds:.3f}",
                                 sensor_rate=f"{rt.sensor_rate:g}", **extra)


def main(args: list[str] | None = None) -> int:
    return hub_main(args, RealtimeHub, "zo-hub-realtime")


if __name__ == "__main__":
    sys.exit(main())
