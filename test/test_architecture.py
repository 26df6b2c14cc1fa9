"""The layout's rules: the core never imports rclpy, and imports run one way.

Layers, lowest first; a module imports only from its own layer or lower ones:
the interface (``zo_msgs_py``), the agent's core, the world, the simulator, bags, analysis,
the world's nodes, the launcher, and last the agent's node (which nothing imports).
``zo_msgs_py`` imports neither ``zo_agent`` nor ``zo_field``, and ``zo_agent`` never
imports ``zo_field``.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parent.parent / "src"
CORE = ["zo_agent", "zo_agent.core.estimator", "zo_agent.core.formation", "zo_agent.core.step",
        "zo_agent.core.certificates", "zo_field.world.fields", "zo_field.world.shapes",
        "zo_field.world.scenario", "zo_field.world.sensing", "zo_field.sim",
        "zo_msgs_py.units"]
LAYERS = ["zo_msgs_py", "zo_agent.core", "zo_field.world", "zo_field.sim", "zo_field.bag",
          "zo_field.analysis", "zo_field.ros", "zo_field.launch", "zo_agent.ros"]


def test_core_modules_do_not_import_rclpy() -> None:
    code = (
        "import sys\n"
        + "".join(f"import {m}\n" for m in CORE)
        + "ros = ('rclpy', 'rosidl_runtime_py')\n"
        + "bad = sorted(m for m in sys.modules if m.split('.')[0] in ros)\n"
        + "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_numba_is_loaded_by_the_first_step_only() -> None:
    """Importing numba costs a process 0.35 s: the hub, the field and the tools, which never
    step, do not load it; the first step (or warm_up) does."""
    code = ("import sys\n"
            "import zo_agent, zo_field.ros.hub, zo_field.ros.field_node, zo_field.bag.tools\n"
            "import zo_field.analysis.report, zo_field.launch.launcher\n"
            "print('numba' in sys.modules)\n"
            "from zo_agent.core import scalar\n"
            "scalar.warm_up()\n"
            "print('numba' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "True"]


def _layer(module: str) -> int:
    if module in ("zo_agent", "zo_agent.__init__"):
        return LAYERS.index("zo_agent.core")  # the package exports its core's API
    if module.startswith("zo_field") and module.count(".") <= 1 and module.split(".")[-1] in (
            "zo_field", "__init__"):
        return LAYERS.index("zo_field.world")
    for depth in (2, 1):
        prefix = ".".join(module.split(".")[:depth])
        if prefix in LAYERS:
            return LAYERS.index(prefix)
    raise AssertionError(f"module {module} belongs to no layer of {LAYERS}")


def _modules() -> list[tuple[str, list[str]]]:
    out = []
    for path in sorted(SRC.rglob("*.py")):
        name = ".".join(path.relative_to(SRC).with_suffix("").parts)
        tree = ast.parse(path.read_text())
        imported = []
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                imported.append(node.module)
            elif isinstance(node, ast.Import):
                imported += [a.name for a in node.names]
        out.append((name, [m for m in imported if m.split(".")[0] in
                           ("zo_msgs_py", "zo_agent", "zo_field")]))
    return out


@pytest.mark.parametrize(("module", "imports"), _modules(), ids=lambda v: v if isinstance(
    v, str) else "")
def test_imports_run_one_way(module: str, imports: list[str]) -> None:
    own = _layer(module)
    for target in imports:
        assert _layer(target) <= own, f"{module} (layer {LAYERS[own]}) imports {target}"
        if module.startswith("zo_msgs_py"):
            assert target.startswith("zo_msgs_py"), f"the interface imports {target}"
        if module.startswith("zo_agent"):
            assert not target.startswith("zo_field"), f"{module} imports {target}"
