#!/usr/bin/env python3
"""Write the Foxglove layout of the live view and of bags: ``docs/zo_formation.foxglove.json``.

    python scripts/foxglove_layout.py [OUT]

A 3D panel on the ``world`` frame showing ``/markers`` (agents, formation edges, the
minimiser), beside three plots: each agent's reading f_k(x_i) with f*_k, each agent's λ,
and each agent's φ. Built with ``foxglove.layouts``
(foxglove-sdk) so the JSON follows Foxglove's schema; the test suite checks the committed
file is what this script writes.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import foxglove.layouts as fl

from zo_msgs_py import topics

#: The agents the plots show (the default scenario has 7).
AGENTS = range(7)
OUT = Path(__file__).resolve().parents[1] / "docs" / "zo_formation.foxglove.json"


def _telemetry(name: str) -> list[fl.PlotSeries]:
    index = topics.TELEMETRY_SCALARS.index(name)
    return [fl.PlotSeries(value=f"{topics.telemetry(i)}.position[{index}]", label=f"agent {i}")
            for i in AGENTS]


def layout() -> fl.Layout:
    scene = fl.ThreeDeePanel(config=fl.ThreeDeeConfig(follow_tf=topics.WORLD_FRAME,
                                                      fixed_frame=topics.WORLD_FRAME))
    readings = fl.PlotPanel(title="reading f_k(x_i) and f*_k", config=fl.PlotConfig(
        paths=[*(fl.PlotSeries(value=f"{topics.measurement(i)}.temperature", label=f"agent {i}")
                 for i in AGENTS),
               fl.PlotSeries(value=f"{topics.FIELD_MIN_VALUE}.temperature", label="f*_k")]))
    weights = fl.PlotPanel(title="λ (weight of Λ)", config=fl.PlotConfig(
        paths=_telemetry("lambda")))
    potential = fl.PlotPanel(title="φ_i (formation potential)", config=fl.PlotConfig(
        paths=_telemetry("phi")))
    plots = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=readings), fl.SplitItem(content=weights),
        fl.SplitItem(content=potential)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=scene), fl.SplitItem(proportion=2, content=plots)]))


def render() -> str:
    return json.dumps(json.loads(layout().to_json()), indent=1, ensure_ascii=False) + "\n"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    out = Path(argv[0]) if argv else OUT
    out.write_text(render())
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
