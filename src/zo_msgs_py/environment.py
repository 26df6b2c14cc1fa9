"""Keep another ROS install out of this environment's processes.

A shell with a system ROS 2 sourced (``source /opt/ros/jazzy/setup.bash``) puts that
install's Python packages on ``PYTHONPATH``, ahead of this virtual environment's, and its
libraries on ``LD_LIBRARY_PATH``: an rclpy from one and librcl from the other do not mix.
:func:`foreign_entries` finds the entries of another install (any entry outside
``sys.prefix`` of ``AMENT_PREFIX_PATH``, ``CMAKE_PREFIX_PATH`` and ``COLCON_PREFIX_PATH``;
entries of ``PYTHONPATH`` and ``LD_LIBRARY_PATH`` under one of those prefixes, under
``/opt/ros``, or holding rclpy or librcl), :func:`clean` drops them from an environment
for the node processes, and :func:`scrub_sys_path` from this process's import path (the
packages of this project call it on import, before anything imports rclpy).

Pure standard library: importing it loads nothing of ROS.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping
from pathlib import Path

PREFIX_VARS = ("AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH", "COLCON_PREFIX_PATH")
SEARCH_VARS = ("PYTHONPATH", "LD_LIBRARY_PATH")
#: What a sourced ROS install also sets; harmless alone, dropped with the rest.
MARKER_VARS = ("ROS_DISTRO", "ROS_VERSION", "ROS_PYTHON_VERSION")

#: ``ZO_EVENT_THREADS=keep`` in a node's environment leaves Fast DDS's event threads under
#: the process's policy (:func:`zo_msgs_py.runtime.demote_event_threads`).
EVENT_THREADS_VAR = "ZO_EVENT_THREADS"

#: sys.path entries dropped by :func:`scrub_sys_path` in this process.
SCRUBBED: list[str] = []


def _inside(path: str, prefix: str) -> bool:
    try:
        return Path(path).resolve().is_relative_to(Path(prefix).resolve())
    except (OSError, ValueError):
        return False


def _is_ros(path: str, prefixes: list[str]) -> bool:
    p = Path(path)
    return (path.startswith("/opt/ros/") or any(_inside(path, q) for q in prefixes)
            or (p / "rclpy").is_dir() or (p / "librcl.so").exists())


def foreign_entries(env: Mapping[str, str], prefix: str = sys.prefix) -> dict[str, list[str]]:
    """Variable → the entries of another ROS install in ``env`` (empty: none)."""
    prefixes = [e for var in PREFIX_VARS for e in env.get(var, "").split(os.pathsep)
                if e and not _inside(e, prefix)]
    out = {var: [e for e in env.get(var, "").split(os.pathsep)
                 if e and not _inside(e, prefix)] for var in PREFIX_VARS}
    for var in SEARCH_VARS:
        out[var] = [e for e in env.get(var, "").split(os.pathsep)
                    if e and not _inside(e, prefix) and _is_ros(e, prefixes)]
    return {var: entries for var, entries in out.items() if entries}


def clean(env: Mapping[str, str], prefix: str = sys.prefix
          ) -> tuple[dict[str, str], dict[str, list[str]]]:
    """(``env`` without another install's entries, what was dropped)."""
    dropped = foreign_entries(env, prefix)
    out = dict(env)
    for var, entries in dropped.items():
        kept = [e for e in env[var].split(os.pathsep) if e and e not in entries]
        if kept:
            out[var] = os.pathsep.join(kept)
        else:
            out.pop(var, None)
    if dropped:
        for var in MARKER_VARS:
            out.pop(var, None)
    return out, dropped


def describe(dropped: Mapping[str, list[str]]) -> str:
    """One line: which variables held which entries."""
    return "; ".join(f"{var}: {os.pathsep.join(entries)}" for var, entries in dropped.items())


def scrub_sys_path() -> None:
    """Keep another install out of this process, before anything imports rclpy.

    Libraries are found through ``LD_LIBRARY_PATH``, which the dynamic loader reads only
    when a process starts: with foreign entries there the process is re-executed once
    with :func:`clean`'s environment (as the ROS wheels' own bootstrap re-executes to set
    it), saying so on stderr. Foreign ``PYTHONPATH`` entries are dropped from ``sys.path``
    (recorded in :data:`SCRUBBED`).
    """
    dropped = foreign_entries(os.environ)
    if dropped.get("LD_LIBRARY_PATH") and REEXEC_MARK not in os.environ and _restartable():
        cleaned, dropped = clean(os.environ)
        cleaned[REEXEC_MARK] = describe(dropped)
        print(f"{Path(sys.argv[0]).name}: another ROS install is sourced in this shell; "
              f"restarting without it: {describe(dropped)}", file=sys.stderr, flush=True)
        os.execve(sys.executable, [sys.executable, *sys.orig_argv[1:]], cleaned)
    foreign = set(dropped.get("PYTHONPATH", []))
    if foreign:
        SCRUBBED.extend(p for p in sys.path if p in foreign)
        sys.path[:] = [p for p in sys.path if p not in foreign]


#: Set in the environment of a process re-executed by :func:`scrub_sys_path`.
REEXEC_MARK = "_ZO_FOREIGN_ROS_LEFT_OUT"


def _restartable() -> bool:
    """Whether this process was started by a command line that can be run again (a script,
    ``-m`` or ``-c``; not an interactive interpreter)."""
    return len(sys.orig_argv) > 1 and not sys.flags.interactive and sys.argv[0] != ""


#: The variable Fast DDS 2.14 reads its XML profile file from.
FASTDDS_PROFILES_VAR = "FASTRTPS_DEFAULT_PROFILES_FILE"
#: The project's profiles, per transport of topic data: ``shm``, each participant's
#: shared-memory port holds 4096 messages, not 512 (``fastdds_profiles.xml``); ``udp``,
#: topic data over UDP on 127.0.0.1 with 4 MiB socket buffers, for runs of many processes
#: (``fastdds_udp.xml``).
FASTDDS_PROFILES = Path(__file__).with_name("fastdds_profiles.xml")
FASTDDS_UDP_PROFILES = Path(__file__).with_name("fastdds_udp.xml")
TRANSPORT_PROFILES = {"shm": FASTDDS_PROFILES, "udp": FASTDDS_UDP_PROFILES}
#: The discovery server's profile (``fast-discovery-server -x``): 4 MiB socket buffers.
FASTDDS_SERVER_PROFILES = Path(__file__).with_name("fastdds_discovery_server.xml")


def fastdds_profile(env: Mapping[str, str], transport: str = "shm"
                    ) -> tuple[dict[str, str], str | None]:
    """(``env`` for a node process with the project's Fast DDS profile for ``transport``
    (:data:`TRANSPORT_PROFILES`), a note or None).

    Only under ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, where rmw_fastrtps adds its own
    shared-memory and UDP transports to the profile's: under any other range the profile's
    transport would be the participant's only one, and it reaches no other host. A profile
    the caller already names in :data:`FASTDDS_PROFILES_VAR` (other than the project's) is
    kept; the note says so, since without the project's profile a run of about 60
    processes stands still for seconds at a time or does not start.

    Raises:
        ValueError: If ``transport`` is not one of :data:`TRANSPORT_PROFILES`.
    """
    if transport not in TRANSPORT_PROFILES:
        raise ValueError(f"transport must be one of {sorted(TRANSPORT_PROFILES)}, "
                         f"got {transport!r}")
    out = dict(env)
    if out.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").upper() != "LOCALHOST":
        return out, None
    own = out.get(FASTDDS_PROFILES_VAR, "")
    ours = {p.resolve() for p in TRANSPORT_PROFILES.values()}
    if own and Path(own).resolve() not in ours:
        return out, (f"keeping {FASTDDS_PROFILES_VAR}={own} from this shell instead of "
                     f"{TRANSPORT_PROFILES[transport]}; without the project's profile a run "
                     "of about 60 processes stands still for seconds at a time or does not "
                     "start")
    out[FASTDDS_PROFILES_VAR] = str(TRANSPORT_PROFILES[transport])
    return out, None
