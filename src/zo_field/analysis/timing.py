"""What a real-time run's bag says about timing: each agent's update rate and input ages.

Every real-time step records the tick of each input it used
(:mod:`zo_agent.ros.realtime`); the age of an input is the step's tick minus the input's,
in seconds. It is relative: a delay that holds back every input alike does not show in
it. The *loop latency* does: from the hub's publishing of the own pose a step used to the
hub's receiving of that step's command, both on the hub's clock (the bag's log times). A
neighbour left out (stale or never heard) counts as left out, not as an age.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from zo_field.bag.reader import RunRecord
from zo_field.world.scenario import Scenario
from zo_msgs_py import topics


def realtime_timing(sc: Scenario, run: RunRecord) -> dict[str, Any]:
    """Per agent: steps, update rate (Hz), median and largest age of its own pose and of
    its neighbours' (s), and the fraction of neighbour inputs left out; and the run's
    duration in seconds."""
    period = sc.dt
    seconds = run.iterations * period
    agents = []
    for i in range(sc.n):
        steps = {k: v for (k, a), v in run.inputs.items() if a == i}
        own = [(k - v["input_self"]) * period for k, v in steps.items()]
        nb, left_out = [], 0
        for k, v in steps.items():
            for j in sc.formation.neighbours[i]:
                s = v.get(topics.input_name(j), topics.INPUT_LEFT_OUT)
                if s == topics.INPUT_LEFT_OUT:
                    left_out += 1
                else:
                    nb.append((k - s) * period)
        asked = len(steps) * len(sc.formation.neighbours[i])
        sent = run.log_times.get("pose", {})
        got = run.log_times.get("cmd", {})
        loop = [(got[(k, i)] - sent[(int(v["input_self"]), i)]) * 1e-9
                for k, v in steps.items()
                if (k, i) in got and (int(v["input_self"]), i) in sent]
        agents.append({
            "agent": i, "steps": len(steps), "rate_hz": sc.realtime.rate_of(i),
            "update_rate_hz": len(steps) / seconds if seconds > 0 else float("nan"),
            "own_age_median_s": _q(own, 0.5), "own_age_max_s": _q(own, 1.0),
            "neighbour_age_median_s": _q(nb, 0.5), "neighbour_age_max_s": _q(nb, 1.0),
            "neighbours_left_out": left_out / asked if asked else 0.0,
            "loop_latency_median_s": _q(loop, 0.5), "loop_latency_max_s": _q(loop, 1.0)})
    return {"tick_seconds": period, "seconds": seconds, "agents": agents}


def _q(values: list[float], q: float) -> float:
    return float(np.quantile(values, q)) if values else float("nan")


def timing_lines(timing: dict[str, Any]) -> list[str]:
    """The report's "Real time" section (markdown)."""
    lines = ["## Real time", "",
             f"A tick (the record's iteration) is {timing['tick_seconds']:g} s; the run lasted "
             f"{timing['seconds']:g} s. Age: the step's tick minus its input's. Loop latency: "
             "from the hub publishing the own pose a step used to the hub receiving its "
             "command (the hub's clock). The recursive "
             "bound is not evaluated: eq. (recursive) assumes each step is taken at the "
             "positions it moves from, which real time does not give.", "",
             "| agent | rate (Hz) | steps | update rate (Hz) | own age median / max (s) | "
             "neighbour age median / max (s) | neighbour inputs left out | "
             "loop latency median / max (s) |",
             "|---|---|---|---|---|---|---|---|"]
    for a in timing["agents"]:
        lines.append(f"| {a['agent']} | {a['rate_hz']:g} | {a['steps']} | "
                     f"{a['update_rate_hz']:.3g} | {a['own_age_median_s']:.3g} / "
                     f"{a['own_age_max_s']:.3g} | {a['neighbour_age_median_s']:.3g} / "
                     f"{a['neighbour_age_max_s']:.3g} | {a['neighbours_left_out']:.3g} | "
                     f"{a['loop_latency_median_s']:.3g} / {a['loop_latency_max_s']:.3g} |")
    return [*lines, ""]
