"""Where a result comes from: code version, package versions, middleware, machine.

The hub stores :func:`run_provenance` in its bag (``metadata.yaml`` ``custom_data``, keys
``provenance.*``), so that a report made later, anywhere, still says how the run was made;
the report adds :func:`tool_provenance` of the process that wrote it.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path

PACKAGES = ("zo-formation", "ros-jazzy-rclpy", "numpy", "mcap", "rosbags", "matplotlib")


def git_commit() -> str:
    """The commit of the source tree this code runs from, ``+dirty`` if it has changes;
    ``unknown`` outside a git checkout (an installed wheel)."""
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--", "."],
                               capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def versions() -> dict[str, str]:
    out = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def machine() -> str:
    return (f"{platform.node()} ({platform.system()} {platform.release()}, "
            f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()})")


def scheduling() -> str:
    """This process's CPU scheduling policy: ``batch`` (SCHED_BATCH, ``zo-launch``'s
    default), ``normal`` (SCHED_OTHER), or the number of another."""
    if not hasattr(os, "sched_getscheduler"):
        return "unknown"
    number = os.sched_getscheduler(0)
    return {os.SCHED_BATCH: "batch", os.SCHED_OTHER: "normal"}.get(number, str(number))


def run_provenance() -> dict[str, str]:
    """What a running node knows of how the run is made (flat strings, for custom_data)."""
    out = {"provenance.git_commit": git_commit(), "provenance.machine": machine(),
           "provenance.rmw": os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp"),
           "provenance.executor": os.environ.get("ZO_EXECUTOR", "events"),
           "provenance.scheduling": scheduling(),
           "provenance.ros_domain_id": os.environ.get("ROS_DOMAIN_ID", "0"),
           "provenance.python": sys.version.split()[0]}
    out.update({f"provenance.version.{k}": v for k, v in versions().items()})
    return out


def tool_provenance() -> dict[str, str]:
    """The same for the process making a report from a bag."""
    return {"git_commit": git_commit(), "machine": machine(),
            **{f"version.{k}": v for k, v in versions().items()}}
