"""The real-time agent node: the agent node, stepping on its own timer.

``zo-launch --mode realtime`` starts this instead of :mod:`zo_agent.ros.node`: same node
name, topics, parameters, checks and telemetry. It does not wait for an iteration's
inputs. What it hears goes to :class:`zo_agent.ros.latest.LatestInputs`; its timer fires at
``rate`` Hz (each period drawn in (1 ± ``jitter``) / rate from a generator seeded by the
scenario's seed and the agent id) and, when a tick newer than its last step's has been
heard, it steps with the newest pose and reading of itself and each neighbour and the
newest range reading, leaving out inputs older than ``staleness`` seconds. The command is a
velocity, u / max(``step_time``, 1 / rate), stamped with the newest tick heard; the hub holds
it for that long at most (so one command moves the agent by u at most). The step cap is
half the lockstep's (:func:`zo_agent.core.step.realtime_params`).

Telemetry adds, after the lockstep's values, ``step_period`` and the tick of every input
the step used (``input_self``, ``input_proximity``, ``input_agent_j``; −1 where left out), so
``zo-verify`` recomputes each command from the bag.

Parameters (besides the agent node's; ``dt`` is the tick period): ``rate`` (Hz),
``jitter`` (fraction), ``staleness`` (s), ``step_time`` (s, the lockstep's dt), ``seed``,
and the emulated network's ``input_delay`` (s) and ``input_loss`` (probability), all
read-only.
"""

from __future__ import annotations

import sys

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor

from zo_agent.core.step import AgentParams, agent_step, realtime_params
from zo_agent.ros.latest import EmulatedNetwork, LatestInputs
from zo_agent.ros.node import AgentNode
from zo_agent.ros.node import main as agent_main
from zo_msgs_py import runtime, topics


class RealtimeAgent(AgentNode):
    """See the module docstring."""

    def __init__(self, agent_id: int, catch_up: bool = False, **kwargs: object) -> None:
        super().__init__(agent_id, catch_up, **kwargs)
        ro = ParameterDescriptor(read_only=True)
        for name, default in (("rate", 10.0), ("jitter", 0.0), ("staleness", 0.5),
                              ("step_time", 0.1), ("input_delay", 0.0), ("input_loss", 0.0)):
            self.declare_parameter(name, default, ro)
        self.declare_parameter("seed", 0, ro)
        self.rate = self._positive("rate")
        self.step_time = self._positive("step_time")
        self.jitter = float(self.get_parameter("jitter").value)
        if not 0.0 <= self.jitter <= 0.5:
            raise ValueError(f"parameter jitter must be in [0, 0.5], got {self.jitter!r}")
        staleness = self._positive("staleness")
        self.latest = LatestInputs(agent_id, self.neighbours, self.d,
                                   max(1, round(staleness / self.dt)))
        self.step_period = max(self.step_time, 1.0 / self.rate)
        seed = int(self.get_parameter("seed").value)
        self.rng = np.random.default_rng([seed, agent_id])
        self.delay = float(self.get_parameter("input_delay").value)
        self.loss = float(self.get_parameter("input_loss").value)
        if not (0.0 <= self.delay <= 10.0 and 0.0 <= self.loss < 1.0):
            raise ValueError(f"parameters input_delay (got {self.delay!r}) and input_loss "
                             f"(got {self.loss!r}) must be in [0, 10] s and [0, 1)")
        self.network = EmulatedNetwork(self.delay, self.loss, [seed, agent_id, 1])
        self.last_tick = -1
        #: The run's last tick: its poses are final, no step is taken on them.
        self.k_final = int(self.get_parameter("iterations").value) or 2**62
        self.steps = 0
        self.step_timer = runtime.steady_timer(self, self._period(), self.on_step_timer)
        self.watchdog.cancel()  # nothing waits for a neighbour (on_watchdog)

    def make_params(self, values: dict[str, object]) -> AgentParams:
        return realtime_params(AgentParams.from_values(values))

    def _positive(self, name: str) -> float:
        value = float(self.get_parameter(name).value)
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"parameter {name} must be a number > 0, got {value!r}")
        return value

    def _period(self) -> float:
        return (1.0 + self.jitter * float(self.rng.uniform(-1.0, 1.0))) / self.rate

    # What is heard goes (through the emulated network, if any) to the newest-inputs
    # store; nothing waits for an iteration.
    def offer_pose(self, j: int, k: int, x: np.ndarray) -> None:
        self.network.send(self.latest.pose, j, k, x)

    def offer_measurement(self, j: int, k: int, y: float) -> None:
        self.network.send(self.latest.measurement, j, k, y)

    def offer_proximity(self, k: int, rel: np.ndarray) -> None:
        self.network.send(self.latest.proximity, k, rel)

    def has_stepped(self) -> bool:
        return self.steps > 0

    def on_watchdog(self) -> None:
        """Real time never waits for a neighbour: a stale one is left out of the step (the
        timer is cancelled at start; nothing to do)."""

    def on_step_timer(self) -> None:
        if self.jitter > 0:
            self.step_timer.timer_period_ns = round(self._period() * 1e9)
        self.network.deliver()
        got = self.latest.snapshot()
        if got is None or got.tick <= self.last_tick or got.tick >= self.k_final:
            return  # nothing newer than the last step, no fresh own inputs, or the end
        self.last_tick = got.tick
        r = agent_step(got.x_self, got.y_self, got.x_nb, got.y_nb, self.c_nb, got.proximity,
                       self.params)
        inputs = {"step_period": self.step_period, "input_self": float(got.stamp_self),
                  "input_proximity": float(got.stamp_proximity)}
        inputs.update({topics.input_name(j): float(s)
                       for j, s in zip(self.neighbours, got.stamp_nb, strict=True)})
        self.steps += 1
        self.publish_step(r, got.tick, self.step_period, inputs)


def main(args: list[str] | None = None) -> int:
    return agent_main(args, RealtimeAgent, "zo-agent-realtime")


if __name__ == "__main__":
    sys.exit(main())
