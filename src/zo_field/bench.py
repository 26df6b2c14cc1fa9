"""Benchmarks: the middleware's limit, lockstep rate, scale, recording, simulator, tracking.

``python scripts/bench.py [--quick] [--out docs/benchmarks.md]`` runs everything on this
machine and writes the figures, with the machine's description, as Markdown. Benchmarks
print figures; nothing here passes or fails on a time.

Every process gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ``ROS_DOMAIN_ID`` of
the benchmark's own.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import pstats
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from zo_field import paper, scenario, sim

DOMAIN = 200 + os.getpid() % 30
DONE_RE = re.compile(r"DONE k=(\d+) seconds=([\d.]+) held=(\d+) cpu_s=([\d.]+) record_s=([\d.]+)")
#: Lockstep rate as a fraction of the 3-process ring rate that issue #5 asks for.
GOAL = 0.12
DEFAULT_DOC: dict[str, Any] = yaml.safe_load(scenario.builtin("default").read_text())


def _env(**extra: str) -> dict[str, str]:
    return dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                PYTHONUNBUFFERED="1", **extra)


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return (f"{cpu}, {os.cpu_count()} cores, {mem:.0f} GiB, {platform.system()} "
            f"{platform.release()}, Python {platform.python_version()}, rclpy (ros-jazzy "
            "wheels) with Fast DDS")


# --------------------------------------------------------------------------- 1. the limit


def ring(n_roles: int, executor: str, seconds: float = 3.0) -> tuple[float, float]:
    """Rounds per second of a closed ring of ``n_roles`` processes, and the CPU seconds
    one process spends per hop (receive, callback, publish)."""
    env = _env(ZO_EXECUTOR=executor)
    cmd = [sys.executable, "-m", "zo_field.bench_ring"]
    others = [subprocess.Popen([*cmd, str(r), str(n_roles), "1000"], env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
              for r in range(1, n_roles)]
    try:
        out = subprocess.run([*cmd, "0", str(n_roles), str(seconds)], env=env,
                             capture_output=True, text=True, timeout=120).stdout
    finally:
        for p in others:
            p.send_signal(2)
        for p in others:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
    m = re.search(r"RING rounds=(\d+) seconds=([\d.]+) cpu_s=([\d.]+)", out)
    if not m:
        raise RuntimeError(f"ring benchmark printed no result: {out!r}")
    rounds = int(m.group(1))
    return rounds / float(m.group(2)), float(m.group(3)) / max(rounds, 1)


# --------------------------------------------------------------------- 2.–4. the system


def launch(doc: dict[str, Any], iterations: int, *, executor: str = "events",
           per_process: int = 1, profile: Path | None = None,
           sample_rss: bool = False) -> dict[str, Any]:
    """One distributed run; returns its figures."""
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "scenario.yaml"
        src.write_text(yaml.safe_dump(doc))
        env = _env(**({"ZO_PROFILE": str(profile)} if profile else {}))
        t0 = time.monotonic()
        proc = subprocess.Popen(
            [sys.executable, "-m", "zo_field.launch", str(src), "--runs-dir", tmp, "--name", "b",
             "--iterations", str(iterations), "--executor", executor, "--agents-per-process",
             str(per_process), "--no-report", "--domain-id", str(DOMAIN)],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        folder = Path(tmp) / "b"
        hub_log = folder / "logs" / "hub.log"
        started = None
        rss: dict[str, float] = {}
        while proc.poll() is None:
            text = hub_log.read_text(errors="replace") if hub_log.exists() else ""
            if started is None and "iteration 0" in text:
                started = time.monotonic() - t0
            if sample_rss and started is not None and not rss and "PROGRESS k=" in text:
                rss = _rss(folder)
            time.sleep(0.05)
        wall = time.monotonic() - t0
        out = proc.stdout.read().decode() if proc.stdout else ""
        if proc.returncode != 0:
            raise RuntimeError(f"run failed ({proc.returncode}): {out[-2000:]}")
        m = DONE_RE.search(hub_log.read_text())
        assert m, "hub printed no DONE line"
        k, seconds, held, cpu, record = (int(m.group(1)), float(m.group(2)), int(m.group(3)),
                                         float(m.group(4)), float(m.group(5)))
        from zo_field.bagtools import info

        facts = info(folder / "bag")
        n = scenario.parse(doc).n
        bag_bytes = (folder / "bag" / "bag.mcap").stat().st_size
        return {"iterations": k, "seconds": seconds, "ips": k / seconds, "held": held,
                "hub_cpu_s": cpu, "record_s": record, "startup_s": started, "wall_s": wall,
                "n": n, "messages": facts["messages"], "topics": facts["topics"],
                "bag_bytes_per_iteration": bag_bytes / max(k, 1), "rss_mib": rss,
                "processes": len(json.loads((folder / "pids.json").read_text()))}


def _rss(folder: Path) -> dict[str, float]:
    out = {}
    for name, pid in json.loads((folder / "pids.json").read_text()).items():
        try:
            for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    out[name] = int(line.split()[1]) / 1024
        except OSError:
            pass
    return out


def expected_messages(sc: scenario.Scenario, k: int) -> int:
    """Messages the protocol publishes in a run of k iterations (what the bag must hold),
    not counting /diagnostics."""
    n = sc.n
    per_iteration = 1 + 1 + n * 5 + 2  # clock, markers, (pose, proximity, measurement,
    #                                    cmd_vel, telemetry) per agent, ground truth (2)
    final = 1 + 1 + n * 2 + 2  # clock, markers, pose and measurement, ground truth
    return per_iteration * k + final


PROFILE_CATEGORIES = (
    ("rclpy executor in C++: wait, take, deserialise (inside spin_once)", "spin_once"),
    ("DDS write (publish)", "publish"),
    ("CDR serialisation (rclpy, markers)", "rclpy_serialize"),
    ("CDR deserialisation (rclpy, diagnostics)", "rclpy_deserialize"),
)
MESSAGES = "message encoding and decoding (Python: rosbags, convert, rclpy message classes)"


def profile_split(folder: Path) -> dict[str, float]:
    """CPU seconds by category over every profiled process (cProfile on process time)."""
    cats = {name: 0.0 for name, _ in PROFILE_CATEGORIES}
    cats |= {MESSAGES: 0.0, "math (core, fields)": 0.0,
             "recording (mcap writer)": 0.0, "node callbacks (Python)": 0.0,
             "rclpy Python layer": 0.0, "other": 0.0}
    for f in folder.glob("*.prof"):
        st = pstats.Stats(str(f))
        for (file, _line, func), (_cc, _nc, tt, _ct, _callers) in st.stats.items():  # type: ignore[attr-defined]
            if file == "~":
                for name, key in PROFILE_CATEGORIES:
                    if key in func:
                        cats[name] += tt
                        break
                else:
                    if "numpy" in func or "linalg" in func:
                        cats["math (core, fields)"] += tt
                    elif "_struct" in func or "pack" in func or "memoryview" in func:
                        cats[MESSAGES] += tt
                    else:
                        cats["other"] += tt
            elif any(m in file for m in ("/msg/_", "zo_msgs_py/convert", "rosbags/")):
                cats[MESSAGES] += tt
            elif any(m in file for m in ("zo_agent/estimator", "zo_agent/formation",
                                         "zo_agent/step", "zo_field/fields", "zo_field/sim",
                                         "numpy/")):
                cats["math (core, fields)"] += tt
            elif "mcap/" in file or "recorder.py" in file:
                cats["recording (mcap writer)"] += tt
            elif any(m in file for m in ("zo_agent/node", "zo_field/hub", "zo_field/field_node",
                                         "zo_msgs_py/runtime")):
                cats["node callbacks (Python)"] += tt
            elif "rclpy/" in file:
                cats["rclpy Python layer"] += tt
            else:
                cats["other"] += tt
    return cats


def _cpu(pid: int) -> float:
    f = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def cpu_per_iteration(doc: dict[str, Any], seconds: float = 8.0) -> dict[str, float]:
    """CPU milliseconds per iteration of each process, from /proc (no profiler), measured
    over ``seconds`` of a running default-scenario run."""
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "scenario.yaml"
        src.write_text(yaml.safe_dump(doc))
        proc = subprocess.Popen(
            [sys.executable, "-m", "zo_field.launch", str(src), "--runs-dir", tmp, "--name", "c",
             "--iterations", "1000000", "--no-report", "--domain-id", str(DOMAIN)],
            env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        folder = Path(tmp) / "c"
        try:
            def k() -> int:
                log = folder / "logs" / "hub.log"
                found = re.findall(r"PROGRESS k=(\d+)", log.read_text()) if log.exists() else []
                return int(found[-1]) if found else 0
            deadline = time.monotonic() + 120
            while k() < 50 and time.monotonic() < deadline:
                time.sleep(0.1)
            pids = json.loads((folder / "pids.json").read_text())
            k0, c0 = k(), {n: _cpu(p) for n, p in pids.items()}
            time.sleep(seconds)
            k1, c1 = k(), {n: _cpu(p) for n, p in pids.items()}
        finally:
            proc.send_signal(2)
            proc.wait(timeout=60)
    return {n: (c1[n] - c0[n]) / max(k1 - k0, 1) * 1e3 for n in pids}


# --------------------------------------------------------------------- 5. the simulator


def lattice_doc(rings: int) -> dict[str, Any]:
    doc = copy.deepcopy(DEFAULT_DOC)
    doc["formation"] = {"shape": "lattice", "side": 4.0, "rings": rings}
    n = 1 + 3 * rings * (rings + 1)
    half = 2.0 * (n ** 0.5) + 5
    doc["initial"] = {"kind": "random_box", "low": [-20 - 2 * half, -20 - 2 * half],
                      "high": [-20.0, -20.0], "min_separation": 1.5}
    return doc


def simulator_rate(rings: int, iterations: int) -> tuple[int, float]:
    sc = scenario.parse(dict(lattice_doc(rings), iterations=iterations))
    t = time.perf_counter()
    sim.simulate(sc)
    return sc.n, sc.n * iterations / (time.perf_counter() - t)


# --------------------------------------------------------------------- 7. replay


def replay_loss(bag_doc: dict[str, Any], rates: list[float]) -> list[tuple[float, int, int]]:
    """(rate, sent, received) for replays of a recorded default run into one subscriber
    of every topic with the recorded QoS."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from zo_field.replay import message_class, recorded_qos

    out = []
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "s.yaml"
        src.write_text(yaml.safe_dump(bag_doc))
        subprocess.run([sys.executable, "-m", "zo_field.launch", str(src), "--runs-dir", tmp,
                        "--name", "r", "--iterations", "300", "--no-report", "--domain-id",
                        str(DOMAIN)], env=_env(), check=True, capture_output=True)
        bag = Path(tmp) / "r" / "bag"
        from zo_field.bagtools import info

        topics_ = info(bag)["topics"]
        qos = recorded_qos(bag)
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=DOMAIN)
        node = Node("replay_counter", context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        count = [0]
        for name, t in topics_.items():
            if name == "/clock":
                continue
            node.create_subscription(message_class(t["type"]), name,
                                     lambda _m: count.__setitem__(0, count[0] + 1),
                                     qos.get(name, 16), raw=True)
        stop = threading.Event()

        def spin() -> None:
            while not stop.is_set():
                ex.spin_once(timeout_sec=0.05)

        th = threading.Thread(target=spin, daemon=True)
        th.start()
        try:
            for rate in rates:
                count[0] = 0
                res = subprocess.run([sys.executable, "-m", "zo_field.replay", str(bag),
                                      "--rate", str(rate), "--json"], env=_env(),
                                     capture_output=True, text=True, timeout=300)
                sent = json.loads(res.stdout[res.stdout.index("{"):])["messages"]
                end = time.monotonic() + 2.0
                while count[0] < sent and time.monotonic() < end:
                    time.sleep(0.05)
                out.append((rate, sent, count[0]))
        finally:
            stop.set()
            th.join(timeout=5)
            node.destroy_node()
            rclpy.try_shutdown(context=ctx)
    return out


# --------------------------------------------------------------------- main


def run(quick: bool) -> str:
    lines = ["# Benchmarks", "", f"Machine: {machine()}.", "",
             f"Produced by `python scripts/bench.py{' --quick' if quick else ''}` on "
             f"{time.strftime('%Y-%m-%d')}; every figure below comes from that run.", ""]
    def log(msg: str) -> None:
        print(msg, flush=True)

    # 1 & 2: the limit and the lockstep, per executor
    lines += ["## 1–2. The middleware's limit and the lockstep rate", "",
              "Ring: one `PointStamped` passed around a closed ring of processes with the "
              "system's QoS; a lockstep iteration needs at least three sequential hops (pose → "
              "measurement → command), so the 3-process ring rate is the ceiling. One-hop "
              "latency = half a 2-process ping-pong round.", "",
              "| executor | one-hop latency | 3-ring rounds/s | CPU per ring hop | lockstep it/s "
              "(median) | runs | ratio to ring |", "|---|---|---|---|---|---|---|"]
    runs_n, k_lock = (2, 300) if quick else (3, 600)
    lock: dict[str, list[dict[str, Any]]] = {}
    for ex in ("events", "single"):
        log(f"ring, {ex}")
        two, _ = ring(2, ex)
        three, hop_cpu = ring(3, ex)
        if ex == "events":
            three_events, hop_events = three, hop_cpu
        log(f"lockstep, {ex}")
        lock[ex] = [launch(DEFAULT_DOC, k_lock, executor=ex) for _ in range(runs_n)]
        med = statistics.median(r["ips"] for r in lock[ex])
        each = ", ".join(f"{r['ips']:.1f}" for r in lock[ex])
        lines.append(f"| {ex} | {1e6 / two / 2:.0f} µs | {three:.0f} | {hop_cpu * 1e6:.0f} µs "
                     f"| {med:.1f} | {each} | {med / three:.3f} |")
    ratio = statistics.median(r["ips"] for r in lock["events"]) / three_events
    lines += ["", f"Lockstep: the default scenario (7 agents, 9 processes, recording on), "
              f"{k_lock} iterations per run. Goal (issue #5): at least {GOAL:.2f} of the ring "
              f"rate with the same executor; measured {ratio:.3f} with the events executor: "
              f"{'met' if ratio >= GOAL else 'not met'}. The ring rate itself varies between "
              "runs on this machine (a shared virtual machine), so compare ratios taken in one "
              "run.", ""]
    form = scenario.parse(DEFAULT_DOC).formation
    deliveries = 8 * form.n + 4 * len(form.edges()) + 3
    floor_ms = deliveries * hop_events * 1e3
    cores = os.cpu_count() or 1
    best = cores * 1e3 / floor_ms
    lines += [f"Why: a ring hop (one take, one Python callback, one publish) costs "
              f"{hop_events * 1e6:.0f} µs of CPU here, while one lockstep iteration of the "
              f"default scenario has {deliveries} deliveries (section 3 counts them), each a "
              f"take and a callback in the receiving process. At the ring's cost per hop that "
              f"is {floor_ms:.1f} ms of CPU per iteration, so {cores} cores allow about "
              f"{best:.0f} it/s, {best / three_events:.3f} of the ring rate, before any "
              f"computation: the ring is bound by latency with cores idle, the lockstep by "
              f"CPU. {GOAL:.2f} would need each delivery to cost about "
              f"{hop_events * best / three_events / GOAL * 1e6:.0f} µs, "
              f"{best / three_events / GOAL:.0%} of a bare ring hop.", ""]

    # profile
    log("profile")
    with tempfile.TemporaryDirectory() as prof:
        launch(DEFAULT_DOC, 300, profile=Path(prof))
        split = profile_split(Path(prof))
    total = sum(split.values())
    cpu_ms = cpu_per_iteration(DEFAULT_DOC)
    agents = [v for n, v in cpu_ms.items() if n.startswith("agent")]
    lines += ["### Where the time goes", "",
              "CPU per iteration of each process, from `/proc` while the default run goes "
              "(no profiler):", "",
              "| process | CPU ms / iteration |", "|---|---|",
              f"| hub | {cpu_ms['hub']:.2f} |", f"| field | {cpu_ms['field']:.2f} |",
              f"| each agent (mean of {len(agents)}) | {statistics.mean(agents):.2f} |",
              f"| **all** | **{sum(cpu_ms.values()):.2f}** |", "",
              f"Two cores give at most {2e3 / sum(cpu_ms.values()):.0f} iterations per second at "
              "this cost: the lockstep is CPU-bound, as the issue expected.", "",
              "Split by kind (cProfile on process time, all 9 processes, 300 iterations; the "
              "profiler inflates the Python-level rows):", "",
              "| category | CPU s | share |", "|---|---|---|"]
    lines += [f"| {k} | {v:.2f} | {v / total:.0%} |" for k, v in
              sorted(split.items(), key=lambda kv: -kv[1]) if v > 0]
    lines += [""]

    # 3: scale
    log("scale")
    lines += ["## 3. Scale", "", "| n | processes | iterations | ms / iteration | "
              "µs / agent-iteration | start-up + discovery s | messages published / iteration "
              "| deliveries / iteration | median RSS / process MiB |",
              "|---|---|---|---|---|---|---|---|---|"]
    for rings, per, k in ((1, 1, 200), (2, 5, 100), (3, 10, 60), (4, 16, 40)):
        if quick and rings > 2:
            break
        doc = lattice_doc(rings)
        r = launch(doc, k, per_process=per, sample_rss=True)
        mem = statistics.median(r["rss_mib"].values()) if r["rss_mib"] else float("nan")
        form = scenario.parse(doc).formation
        deliveries = 8 * form.n + 4 * len(form.edges()) + 3
        lines.append(f"| {r['n']} | {r['processes']} | {k} | {1e3 / r['ips']:.1f} | "
                     f"{1e6 / r['ips'] / r['n']:.0f} | {r['startup_s']:.1f} | "
                     f"{r['messages'] / k:.0f} | {deliveries} | {mem:.0f} |")
    lines += ["", "n = 7 is the hexagon with centre (one agent per process); 19, 37, 61 are "
              "hexagonal lattices with 5, 10, 16 agents per process. Deliveries per iteration "
              "(subscriber callbacks) are 8n + 4|E| + 3: each pose goes to the field, its agent "
              "and its neighbours; each reading to its agent, its neighbours and the recorder; "
              "range reading, command and telemetry once; /clock to n + 1 nodes; ground truth "
              "twice. They grow linearly in n (|E| ≤ 3n on a lattice), and so does the time: "
              "the time per agent-iteration stays flat.", ""]

    # 4: recording
    r = lock["events"][0]
    sc = scenario.parse(DEFAULT_DOC)
    exp = expected_messages(sc, r["iterations"])
    in_bag = r["messages"] - r["topics"].get("/diagnostics", {}).get("count", 0)
    lines += ["## 4. Recording", "", "| published (protocol) | in the bag | lost | bag bytes / "
              "iteration | recorder's share of the hub's CPU |", "|---|---|---|---|---|",
              f"| {exp} | {in_bag} | {exp - in_bag} | {r['bag_bytes_per_iteration']:.0f} | "
              f"{r['record_s'] / r['hub_cpu_s']:.0%} |", ""]

    # 5: simulator
    log("simulator")
    lines += ["## 5. Reference simulator", "", "| n | agent-iterations / s |", "|---|---|"]
    for rings in (1, 2, 3, 4, 5, 6):
        n, rate = simulator_rate(rings, 30 if quick else 60)
        lines.append(f"| {n} | {rate:.0f} |")
    t = time.perf_counter()
    sim.simulate(sc, iterations=k_lock)
    t_sim = time.perf_counter() - t
    t_dist = statistics.median(x["seconds"] for x in lock["events"])
    lines += ["", f"Default scenario, {k_lock} iterations: distributed {t_dist:.2f} s, "
              f"simulator {t_sim:.2f} s, ratio {t_dist / t_sim:.1f}.", ""]

    # 6: tracking quality
    log("tracking quality")
    lines += ["## 6. Tracking quality (reference simulator, 5 seeds)", "",
              "Steady state = the last third of the run. Readings per agent per iteration: "
              "1 for the paper's method, no formation and centralised; 0 (a gradient instead) "
              "for the exact oracle; 2 for the two-point estimator.", ""]
    other = copy.deepcopy(DEFAULT_DOC)
    other["name"] = "sinusoidal"
    other["field"] = {"kind": "sinusoidal", "scale": 1.0,
                      "path": {"kind": "circle", "centre": [0.0, 0.0], "radius": 10.0,
                               "speed": 0.05}}
    k_track = 1500 if quick else 3000
    for doc in (DEFAULT_DOC, other):
        table, _, _ = paper.run_seeds(doc, list(range(5)), list(sim.METHODS), k_track)
        lines += [f"**{doc['name']}** ({doc['field']['kind']} field, {k_track} iterations)", "",
                  "| method | readings / agent-iteration | mean f − f* | mean ‖x̄ − x*‖ | "
                  "min distance |", "|---|---|---|---|---|"]
        for m, rows in table.items():
            lines.append(f"| {m} | {sim.METHODS[m][1]} | "
                         f"{np.mean([r['mean_error'] for r in rows]):.3g} | "
                         f"{np.mean([r['mean_centroid_distance'] for r in rows]):.3g} | "
                         f"{np.min([r['min_pairwise_distance'] for r in rows]):.3g} |")
        lines.append("")

    # 7: replay
    log("replay")
    rates = [1.0, 2.0, 5.0, 10.0] if quick else [1.0, 2.0, 5.0, 10.0, 20.0, 50.0]
    lines += ["## 7. Replay (zo-replay)", "", "A recorded 300-iteration default run replayed "
              "into one subscriber of every topic (recorded QoS):", "",
              "| rate | sent | received | lost |", "|---|---|---|---|"]
    for rate, sent, got in replay_loss(DEFAULT_DOC, rates):
        lines.append(f"| {rate:g}× | {sent} | {got} | {sent - got} |")
    lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="fewer runs and sizes")
    p.add_argument("--out", type=Path, default=Path("docs/benchmarks.md"))
    args = p.parse_args(argv)
    text = run(args.quick)
    args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
