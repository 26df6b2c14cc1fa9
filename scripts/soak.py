#!/usr/bin/env python3
"""Soak benchmark: one long default run, measured from outside the product.

    python scripts/soak.py [--iterations 100000] [--period 5] [--runs-dir runs]

Starts ``zo-launch`` (default scenario, recording on, no report), samples every node
process's resident memory (/proc/PID/status VmRSS) against the hub's iteration every
``--period`` seconds, and at the end checks the bag: closed and indexed (an MCAP summary),
every message of every iteration there (per-topic counts from the summary), nothing lost.
Prints a table (RSS at the first and last sample after warm-up, growth per 10,000
iterations from a least-squares fit) and writes ``soak.json`` into the run folder.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from zo_field.world import scenario
from zo_msgs_py import topics
from zo_msgs_py.status import STATUS_FILE, StatusReader


def rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def hub_iteration(status: StatusReader) -> int:
    """The newest iteration on the run's status channel (−1 before any)."""
    status.poll()
    return status.iteration()


def expected_counts(n: int, iterations: int) -> dict[str, int]:
    out = {topics.CLOCK: iterations + 1}
    for i in range(n):
        out |= {topics.pose(i): iterations + 1, topics.proximity(i): iterations,
                topics.measurement(i): iterations + 1, topics.command(i): iterations,
                topics.telemetry(i): iterations}
    return out


def main(argv: list[str] | None = None) -> int:
    """The soak, start to verdict. Long on purpose: one sampling loop and one check of
    the bag, read top to bottom as the protocol of the measurement."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--iterations", type=int, default=100_000)
    p.add_argument("--period", type=float, default=5.0, help="seconds between samples")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"))
    p.add_argument("--name", default="soak")
    args = p.parse_args(argv)
    sc = scenario.load(scenario.builtin("default"))
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    out_log = args.runs_dir / f"{args.name}-launcher.log"
    args.runs_dir.mkdir(parents=True, exist_ok=True)
    with out_log.open("wb") as log:
        proc = subprocess.Popen([sys.executable, "-m", "zo_field.launch", "--iterations",
                                 str(args.iterations), "--no-report", "--runs-dir",
                                 str(args.runs_dir), "--name", args.name],
                                stdout=log, stderr=subprocess.STDOUT, env=env)
        folder: Path | None = None
        status: StatusReader | None = None
        samples: list[dict[str, object]] = []
        t0 = time.monotonic()
        try:
            while proc.poll() is None:
                time.sleep(args.period)
                if folder is None:
                    m = re.search(r"output (\S+)", out_log.read_text(errors="replace"))
                    if not m:
                        continue
                    folder = Path(m.group(1))
                    status = StatusReader(folder / STATUS_FILE)
                pids_file = folder / "pids.json"
                if not pids_file.exists():
                    continue
                pids = json.loads(pids_file.read_text())
                assert status is not None
                k = hub_iteration(status)
                if k < 0:
                    continue
                samples.append({"t": time.monotonic() - t0, "k": k,
                                "rss_kib": {name: rss_kib(pid) for name, pid in pids.items()}})
                print(f"\rsoak: iteration {k}/{args.iterations}", end="", flush=True)
        except KeyboardInterrupt:
            proc.terminate()
        code = proc.wait()
    print()
    wall = time.monotonic() - t0
    if code != 0 or folder is None:
        print(f"soak: zo-launch exited with status {code}; see {out_log}", file=sys.stderr)
        return 1
    with (folder / "bag" / "bag.mcap").open("rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None or summary.statistics is None:
        print("soak: the bag has no summary (not closed)", file=sys.stderr)
        return 1
    stats = summary.statistics
    got = {summary.channels[cid].topic: n for cid, n in stats.channel_message_counts.items()}
    lost = {t: (n, got.get(t, 0)) for t, n in expected_counts(sc.n, args.iterations).items()
            if got.get(t, 0) != n}
    warm = [s for s in samples if int(s["k"]) >= args.iterations // 10]  # type: ignore[call-overload]
    names = sorted({name for s in warm for name in s["rss_kib"]})  # type: ignore[attr-defined]
    rows = []
    for name in names:
        pts = [(int(s["k"]), s["rss_kib"][name]) for s in warm  # type: ignore[call-overload,index]
               if s["rss_kib"].get(name) is not None]  # type: ignore[attr-defined]
        if len(pts) < 3:
            continue
        k, r = np.array(pts, dtype=float).T
        slope = float(np.polyfit(k, r, 1)[0])
        rows.append({"process": name, "rss_first_mib": r[0] / 1024, "rss_last_mib": r[-1] / 1024,
                     "growth_kib_per_10k": slope * 10_000})
    bag_bytes = (folder / "bag" / "bag.mcap").stat().st_size
    result = {"iterations": args.iterations, "wall_seconds": wall,
              "iterations_per_second": args.iterations / wall, "bag_bytes": bag_bytes,
              "messages": stats.message_count, "lost": lost, "rss": rows,
              "samples": samples}
    (folder / "soak.json").write_text(json.dumps(result, indent=1))
    print(f"soak: {args.iterations} iterations in {wall:.0f} s "
          f"({args.iterations / wall:.1f} it/s), bag {bag_bytes / 2**20:.0f} MiB, "
          f"{stats.message_count} messages, lost: {lost or 'none'}")
    print("| process | RSS after warm-up (MiB) | RSS at the end (MiB) "
          "| growth per 10,000 it (KiB) |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| {r['process']} | {r['rss_first_mib']:.1f} | {r['rss_last_mib']:.1f} | "
              f"{r['growth_kib_per_10k']:.1f} |")
    return 0 if not lost else 1


if __name__ == "__main__":
    sys.exit(main())
