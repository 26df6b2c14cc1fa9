#!/usr/bin/env python3
"""Real-time mode against agent rate, network delay and loss, and lockstep (docs/realtime.md).

    python scripts/realtime_study.py [--duration 40] [--out runs/realtime]
                                     [--only rates|network|hosts] [--netem]

Every run is the default scenario started beside the path (``NEAR``), so that tens of
seconds reach the steady state, recorded and reported as ``zo-launch`` does.

* **rates**: ``zo-launch --mode realtime --rate R`` for R in ``RATES``; the sensor rate is
  max(20, R) Hz (an agent cannot step more often than new ticks come) and the physics rate
  10× that.
* **network**: every input an agent hears delayed and lost as in ``NETWORK``
  (``realtime.input_delay``, ``realtime.input_loss``: emulated in the receiving agent,
  because this machine's kernel has no ``tc netem``, "Specified qdisc kind is unknown").
* **two hosts** (needs root and iproute2; says so and skips otherwise): two network
  namespaces joined by one veth pair, host A running the field, the hub and agents 0–2,
  host B agents 3–6, DDS discovering over the link (subnet discovery and a static peer
  list), never localhost. Where ``tc netem`` exists, ``--netem`` adds the delay and loss of
  ``NETWORK`` on both ends of the link instead of emulating them.
* **lockstep**: the reference simulator on the same scenario for the same seconds.

Writes ``OUT/table.md``, ``OUT/summary.json``, ``OUT/realtime.png`` and each run's folder.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from zo_field import sim
from zo_field.analysis.report import write_report
from zo_field.bag.reader import load_run
from zo_field.launch.launcher import node_parameters, ros_env
from zo_field.world import scenario
from zo_field.world.timing import realtime_document
from zo_msgs_py.status import STATUS_FILE, StatusReader

NEAR = "initial={kind: random_box, low: [0.0, -16.0], high: [12.0, -6.0], min_separation: 1.5}"
RATES = (5.0, 10.0, 20.0, 50.0, 100.0)
#: (delay in ms, loss in %) of every input an agent hears.
NETWORK = ((20, 0), (50, 0), (100, 0), (200, 0), (0, 5), (0, 20), (50, 5))
TAG = f"zs{os.getpid() % 10000}"
SUBNET = f"10.{150 + os.getpid() % 50}.{os.getpid() % 250}"


def _doc() -> dict[str, Any]:
    return scenario.apply_overrides(yaml.safe_load(scenario.builtin("default").read_text()),
                                    [NEAR])


def _rates(rate: float) -> list[str]:
    sensor = max(20.0, rate)
    return ["--set", f"realtime.sensor_rate={sensor:g}",
            "--set", f"realtime.physics_rate={10 * sensor:g}"]


def _row(summary: dict[str, Any], dt: float, **what: Any) -> dict[str, Any]:
    """One line of the table from a run's summary.json."""
    agents = (summary.get("realtime") or {}).get("agents") or []

    def med(key: str) -> float:
        vals = [a[key] for a in agents if math.isfinite(a[key])]
        return float(np.median(vals)) if vals else math.nan

    def worst(key: str) -> float:
        vals = [a[key] for a in agents if math.isfinite(a[key])]
        return float(max(vals)) if vals else math.nan

    track = summary.get("tracking_at")
    return {**what, "mean_error": summary["mean_error"],
            "mean_potential": summary["mean_potential"],
            "min_distance": summary["min_pairwise_distance"],
            "tracking_s": None if track is None else round(track * dt, 2),
            "update_hz": med("update_rate_hz"), "age_nb_median_s": med("neighbour_age_median_s"),
            "age_nb_max_s": worst("neighbour_age_max_s"),
            "loop_median_s": med("loop_latency_median_s"),
            "loop_max_s": worst("loop_latency_max_s"),
            "left_out": med("neighbours_left_out")}


def lockstep(duration: float) -> dict[str, Any]:
    sc = scenario.parse(_doc())
    sc = sc.replace(iterations=round(duration / sc.dt))
    m = sim.metrics(sim.simulate(sc), sc)
    return _row(m, sc.dt, mode="lockstep", setting="reference simulator, dt 0.1 s")


def _launch(name: str, duration: float, out: Path, *extra: str) -> dict[str, Any]:
    """One ``zo-launch --mode realtime`` run; its summary.json."""
    if (out / name).exists():
        shutil.rmtree(out / name)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    subprocess.run([sys.executable, "-m", "zo_field.launch", "--mode", "realtime",
                    "--duration", f"{duration:g}", "--set", NEAR, *extra,
                    "--runs-dir", str(out), "--name", name],
                   check=True, env=env, stdout=subprocess.DEVNULL)
    return dict(json.loads((out / name / "summary.json").read_text()))


def rate_run(rate: float, duration: float, out: Path) -> dict[str, Any]:
    summary = _launch(f"rate_{rate:g}", duration, out, "--rate", f"{rate:g}", *_rates(rate))
    return _row(summary, 1.0 / max(20.0, rate), mode="realtime", setting=f"{rate:g} Hz")


def emulated_run(delay_ms: int, loss: int, duration: float, out: Path) -> dict[str, Any]:
    summary = _launch(f"net_{delay_ms}ms_{loss}pct", duration, out,
                      "--set", f"realtime.input_delay={delay_ms / 1000:g}",
                      "--set", f"realtime.input_loss={loss / 100:g}")
    return _row(summary, 0.05, mode="realtime, emulated network",
                setting=f"delay {delay_ms} ms, loss {loss}%")


# -- two hosts ------------------------------------------------------------------------------

def _sh(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True, text=True)


@contextlib.contextmanager
def two_hosts() -> Iterator[dict[str, str]]:
    """Namespaces A and B with addresses on one veth pair; removed on exit."""
    ns = {"a": f"{TAG}a", "b": f"{TAG}b"}
    addr = {"a": f"{SUBNET}.1", "b": f"{SUBNET}.2"}
    try:
        for h in "ab":
            _sh("ip", "netns", "add", ns[h])
            _sh("ip", "-n", ns[h], "link", "set", "lo", "up")
        _sh("ip", "link", "add", f"{TAG}a0", "netns", ns["a"], "type", "veth", "peer", "name",
            f"{TAG}b0", "netns", ns["b"])
        for h in "ab":
            dev = f"{TAG}{h}0"
            _sh("ip", "-n", ns[h], "addr", "add", f"{addr[h]}/24", "dev", dev)
            _sh("ip", "-n", ns[h], "link", "set", dev, "up")
            _sh("ip", "-n", ns[h], "route", "add", "224.0.0.0/4", "dev", dev)
        yield {**ns, "peers": ";".join(addr.values())}
    finally:
        for h in "ab":
            subprocess.run(["ip", "netns", "del", ns[h]], capture_output=True)


def _netem(ns: dict[str, str], delay_ms: int, loss: int) -> None:
    for h in "ab":
        dev = f"{TAG}{h}0"
        subprocess.run(["ip", "netns", "exec", ns[h], "tc", "qdisc", "del", "dev", dev, "root"],
                       capture_output=True)
        if delay_ms or loss:
            _sh("ip", "netns", "exec", ns[h], "tc", "qdisc", "add", "dev", dev, "root", "netem",
                "delay", f"{delay_ms}ms", "loss", f"{loss}%", "limit", "100000")


def hosts_run(ns: dict[str, str], delay_ms: int, loss: int, duration: float,
              out: Path) -> dict[str, Any]:
    """One real-time run on two namespaces, with netem's delay and loss on the link."""
    folder = out / f"hosts_{delay_ms}ms_{loss}pct"
    if folder.exists():
        shutil.rmtree(folder)
    (folder / "logs").mkdir(parents=True)
    base = scenario.parse(_doc())
    doc = realtime_document(_doc(), base.dt, base.realtime, duration)
    sc = scenario.parse(doc)
    path = folder / "scenario.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    params = folder / "params.yaml"
    params.write_text(yaml.safe_dump(node_parameters(
        sc, path.resolve(), (folder / "bag").resolve(), sc.iterations, 0.5,
        status_file=(folder / STATUS_FILE).resolve()), sort_keys=False))
    _netem(ns, delay_ms, loss)
    env = ros_env(90, "subnet", ns["peers"])
    ros = ["--ros-args", "--params-file", str(params)]
    plan = [("a", "field", ["zo_field.ros.field_node"]),
            ("a", "hub", ["zo_field.ros.realtime_hub"]),
            ("a", "agents_0-2", ["zo_agent.ros.realtime", "--ids", "0,1,2"]),
            ("b", "agents_3-6", ["zo_agent.ros.realtime", "--ids", "3,4,5,6"])]
    procs = {}
    try:
        for h, name, module in plan:
            with (folder / "logs" / f"{name}.log").open("wb") as log:
                procs[name] = subprocess.Popen(
                    ["ip", "netns", "exec", ns[h], sys.executable, "-m", *module, *ros],
                    env=env, stdout=log, stderr=subprocess.STDOUT)
        status = StatusReader(folder / STATUS_FILE)
        deadline = time.monotonic() + duration + 120
        while procs["hub"].poll() is None and time.monotonic() < deadline:
            time.sleep(0.5)
        status.poll()
        if status.last("done") is None:
            raise RuntimeError(f"{folder}: the run did not finish (see {folder / 'logs'})")
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        t_end = time.monotonic() + 20
        while time.monotonic() < t_end and any(p.poll() is None for p in procs.values()):
            time.sleep(0.1)
        for p in procs.values():
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)
    sc_bag, run = load_run(folder / "bag")
    summary = write_report(sc_bag, run, folder, title=f"{delay_ms} ms, {loss}% loss",
                           bag=folder / "bag")
    return _row(summary, sc.dt, mode="realtime, 2 hosts (netns)",
                setting=f"netem delay {delay_ms} ms, loss {loss}%" if delay_ms or loss
                else "no added delay")


def can_make_hosts(netem: bool) -> str | None:
    """Why the two-host runs cannot be made here (None: they can)."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    for tool in ("ip", "tc") if netem else ("ip",):
        if shutil.which(tool) is None:
            return f"{tool} (iproute2) is not installed"
    return None


def reported(out: Path) -> list[dict[str, Any]]:
    """The rows of the runs already in ``out``, each reported again from its bag."""
    rows = []
    for rate in RATES:
        if (out / f"rate_{rate:g}" / "bag").exists():
            rows.append(_row(_report(out / f"rate_{rate:g}"), 1.0 / max(20.0, rate),
                             mode="realtime", setting=f"{rate:g} Hz"))
    for delay_ms, loss in NETWORK:
        if (out / f"net_{delay_ms}ms_{loss}pct" / "bag").exists():
            rows.append(_row(_report(out / f"net_{delay_ms}ms_{loss}pct"), 0.05,
                             mode="realtime, emulated network",
                             setting=f"delay {delay_ms} ms, loss {loss}%"))
    for folder in sorted(out.glob("hosts_*")):
        delay_ms, loss = (int(v) for v in re.findall(r"\d+", folder.name))
        rows.append(_row(_report(folder), 0.05, mode="realtime, 2 hosts (netns)",
                         setting=f"netem delay {delay_ms} ms, loss {loss}%" if delay_ms or loss
                         else "no added delay"))
    return rows


def _report(folder: Path) -> dict[str, Any]:
    sc, run = load_run(folder / "bag")
    return write_report(sc, run, folder, title=folder.name, bag=folder / "bag")


# -- output ---------------------------------------------------------------------------------

COLUMNS = (("mode", "mode"), ("setting", "setting"), ("mean_error", "steady mean f − f*"),
           ("mean_potential", "steady mean Σφ"), ("min_distance", "min distance"),
           ("tracking_s", "tracking from (s)"), ("update_hz", "median update rate (Hz)"),
           ("age_nb_median_s", "neighbour input age median (s)"),
           ("age_nb_max_s", "neighbour input age max (s)"),
           ("loop_median_s", "loop latency median (s)"), ("loop_max_s", "loop latency max (s)"),
           ("left_out", "neighbour inputs left out"))


def _cell(v: Any) -> str:
    if v is None:
        return "never"
    if isinstance(v, float) and math.isnan(v):
        return "–"
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def write(rows: list[dict[str, Any]], out: Path) -> None:
    lines = ["| " + " | ".join(t for _, t in COLUMNS) + " |",
             "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(_cell(r.get(k)) for k, _ in COLUMNS) + " |" for r in rows]
    (out / "table.md").write_text("\n".join(lines) + "\n")
    (out / "summary.json").write_text(json.dumps(rows, indent=2))
    print("\n".join(lines))
    figure(rows, out / "realtime.png")


def figure(rows: list[dict[str, Any]], path: Path) -> None:
    """Top: against the agent rate; bottom: against the emulated input delay (no loss);
    lockstep dashed, r_safe dotted."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ref = next((r for r in rows if r["mode"] == "lockstep"), None)
    rate = [(float(r["setting"].split()[0]), r) for r in rows if r["mode"] == "realtime"]
    delay = [(float(r["setting"].split()[1]), r) for r in rows
             if r["mode"] == "realtime, emulated network" and r["setting"].endswith(" 0%")]
    series = (("mean_error", "steady mean f − f*", True), ("mean_potential", "steady mean Σφ",
                                                          False),
              ("min_distance", "min distance", False))
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.4))
    for row, (points, xlabel) in enumerate(((rate, "agent rate (Hz)"),
                                            (delay, "input delay (ms), 10 Hz"))):
        for ax, (key, label, log) in zip(axes[row], series, strict=True):
            if points:
                ax.plot([x for x, _ in points], [r[key] for _, r in points], "o-",
                        label="real time")
            if ref is not None:
                ax.axhline(ref[key], color="k", ls="--", label="lockstep")
            if key == "min_distance":
                ax.axhline(1.0, color="r", ls=":", label="r_safe")
            if row == 0:
                ax.set_xscale("log")
            if log:
                ax.set_yscale("log")
            ax.set_xlabel(xlabel)
            ax.set_title(label)
            ax.grid(alpha=0.3)
    axes[0][2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=40.0)
    p.add_argument("--out", type=Path, default=Path("runs/realtime"))
    p.add_argument("--only", choices=["rates", "network", "hosts"], default=None)
    p.add_argument("--report-only", action="store_true",
                   help="no runs: report the bags already in OUT again and rebuild the table")
    p.add_argument("--netem", action="store_true",
                   help="two hosts with tc netem on the link (needs sch_netem in the kernel)")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = [lockstep(args.duration)]
    if args.report_only:
        write(rows + reported(args.out), args.out)
        return 0
    if args.only in (None, "rates"):
        for rate in RATES:
            rows.append(rate_run(rate, args.duration, args.out))
            print(rows[-1], flush=True)
    if args.only in (None, "network"):
        for delay_ms, loss in NETWORK:
            rows.append(emulated_run(delay_ms, loss, args.duration, args.out))
            print(rows[-1], flush=True)
    if args.only in (None, "hosts"):
        why = can_make_hosts(args.netem)
        if why:
            print(f"realtime_study: skipping the two-host runs: {why}", file=sys.stderr)
        else:
            with two_hosts() as ns:
                for delay_ms, loss in ((0, 0), *(NETWORK if args.netem else ())):
                    rows.append(hosts_run(ns, delay_ms, loss, args.duration, args.out))
                    print(rows[-1], flush=True)
    write(rows, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
