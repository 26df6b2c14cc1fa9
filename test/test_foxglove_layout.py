"""The Foxglove layout in docs/ is what scripts/foxglove_layout.py writes, and it plots only
topics and fields a run has."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

from zo_msgs_py import topics

ROOT = Path(__file__).resolve().parents[1]


def _script():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("foxglove_layout",
                                                  ROOT / "scripts" / "foxglove_layout.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_committed_layout_is_the_generated_one() -> None:
    committed = (ROOT / "docs" / "zo_formation.foxglove.json").read_text()
    assert committed == _script().render(), "run: python scripts/foxglove_layout.py"


def test_the_layout_plots_only_what_a_run_publishes() -> None:
    text = (ROOT / "docs" / "zo_formation.foxglove.json").read_text()
    paths = re.findall(r'"value": "([^"]+)"', text)
    known = topics.all_topics(7)
    n_tel = len(topics.telemetry_names(2))
    assert paths
    for path in paths:
        topic, _, fieldpath = path.partition(".")
        assert topic in known, path
        m = re.fullmatch(r"position\[(\d+)\]", fieldpath)
        assert fieldpath == "temperature" or (m and int(m.group(1)) < n_tel), path
    assert json.loads(text)["content"]["items"][0]["content"]["panelType"] == "ThreeDee"
