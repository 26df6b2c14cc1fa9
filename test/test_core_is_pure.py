"""The math never imports rclpy: importing the core in a fresh interpreter loads no ROS."""

from __future__ import annotations

import subprocess
import sys

CORE = ["zo_agent.estimator", "zo_agent.formation", "zo_agent.step", "zo_agent.certificates",
        "zo_field.fields", "zo_field.shapes", "zo_field.scenario", "zo_field.sim"]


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
