"""The benchmark's middleware probes run over real processes and DDS.

They print figures, so nothing here checks a speed: only that the ring closes, that a
burst of several messages per hop completes rounds, that the skeleton of the lockstep
graph completes its iterations in every node, and that bad arguments are refused.
"""

from __future__ import annotations

import itertools
import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest
from bench import suite as bench

from zo_msgs_py.status import STATUS_FILE


@pytest.mark.parametrize(("roles", "fan"), [(3, 1), (2, 4)])
def test_ring_completes_rounds(monkeypatch: pytest.MonkeyPatch, domain: int, roles: int,
                               fan: int) -> None:
    monkeypatch.setattr(bench, "DOMAIN", domain)
    rate, cpu_per_delivery = bench.ring(roles, "events", seconds=0.5, fan=fan)
    assert rate > 0.0
    assert 0.0 < cpu_per_delivery < 0.5  # seconds: some CPU, and not absurd


@pytest.mark.parametrize("args", [["0", "1", "1"], ["2", "2", "1"], ["0", "3", "1", "0"]])
def test_ring_refuses_bad_arguments(args: list[str]) -> None:
    res = subprocess.run([sys.executable, "-m", "bench.ring", *args],
                         capture_output=True, text=True, timeout=60,
                         env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"))
    assert res.returncode == 2
    assert f"role {args[0]}, {args[1]} roles" in res.stderr


def test_thread_accounting_of_this_process() -> None:
    total, dds, switches, slices = bench._threads(os.getpid())
    assert total > 0.0
    assert 0.0 <= dds <= total
    assert switches >= 0 and slices >= 1  # this thread is running now


def test_per_iteration_figures_come_from_the_middle_of_the_run() -> None:
    # Samples every 0.5 s of one process whose CPU grows 1 ms per iteration inside the run
    # (10 iterations per second from t = 10 to t = 20) and 1 s per sample outside it: only
    # the samples over the middle, 1 s in from each end, may count.
    def sample(t: float) -> tuple[float, dict[str, tuple[float, float, int, int]]]:
        inside = min(max(t - 10.0, 0.0), 10.0)
        cpu = inside * 10 * 1e-3 + (t - inside) * 2.0
        return t, {"p": (cpu, cpu / 4, int(inside * 10 * 3), int(inside * 10 * 4))}

    sampled = [sample(t / 2) for t in range(0, 61)]
    got = bench._sampled_per_iteration(sampled, 10.0, 10.0, 100)["p"]
    assert got == pytest.approx({"cpu_ms": 1.0, "dds_ms": 0.25, "wakeups": 3.0,
                                 "slices": 4.0})
    # A run of 1 s has a margin of 0.2 s and a single sample in it: too few.
    with pytest.raises(RuntimeError, match=r"1\.0 s has 1 samples"):
        bench._sampled_per_iteration(sampled, 10.0, 1.0, 10)


@pytest.mark.parametrize("clock_subscribers", [False, True])
def test_skeleton_runs_the_lockstep_graph(monkeypatch: pytest.MonkeyPatch, domain: int,
                                          clock_subscribers: bool) -> None:
    monkeypatch.setattr(bench, "DOMAIN", domain)
    # skeleton() raises unless every node answered all iterations.
    rate, cpu_ms = bench.skeleton("events", iterations=50, clock_subscribers=clock_subscribers)
    assert rate > 0.0
    assert cpu_ms > 0.0


def test_skeleton_with_the_essential_work_records_and_reports_each_process(
        monkeypatch: pytest.MonkeyPatch, domain: int) -> None:
    monkeypatch.setattr(bench, "DOMAIN", domain)
    per: dict[str, dict[str, float]] = {}
    # Long enough for samples from 1 s after the start to 1 s before the end.
    rate, cpu_ms = bench.skeleton("events", iterations=1000, essential=True, per_process=per)
    assert rate > 0.0 and cpu_ms > 0.0
    assert set(per) == {"hub", "field", *(f"agent_{i}" for i in range(7))}
    for figures in per.values():
        # Every switch out is followed by a switch in (up to one per thread at the edges).
        assert figures["cpu_ms"] > 0.0 and figures["slices"] >= 0.9 * figures["wakeups"] > 0.0


def test_the_in_process_graphs_are_the_lockstep(domain: int,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """The product's nodes wired by direct calls run the real lockstep: the positions
    they reach are the simulator's, bit for bit; the skeleton completes too."""
    from bench import inprocess

    from zo_field import sim
    from zo_field.world import scenario

    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    us, k, x = inprocess.measure("product", 20)
    assert set(us) == {"hub", "field", "agents"} and all(v > 0.0 for v in us.values())
    sc = scenario.load(scenario.builtin("default"))
    assert k == inprocess.WARM_UP + 20
    assert np.array_equal(x, sim.simulate(sc, iterations=k).x[k])
    us, k, x = inprocess.measure("skeleton", 20)
    assert all(v > 0.0 for v in us.values()) and x is None


def test_deliveries_per_iteration_of_the_default_scenario() -> None:
    # 7 agents, 12 formation edges: 7·7 + 4·12 + 2, and 8 more with the /clock subscribers.
    assert bench.deliveries_per_iteration(7, 12) == 99
    assert bench.deliveries_per_iteration(7, 12, clock=True) == 107


def test_the_profile_names_the_products_own_functions(tmp_path) -> None:
    import cProfile
    import time

    import numpy as np

    from zo_agent import AgentParams, agent_step

    prof = cProfile.Profile(time.process_time)
    nb = np.array([[4.0, 0.0], [0.0, 4.0]])
    params = AgentParams(lipschitz=12.0, lipschitz_phi=8.0)
    prof.runcall(lambda: [agent_step(np.zeros(2), 1.0, nb, np.ones(2), -nb, np.zeros((0, 2)),
                                     params) for _ in range(50)])
    prof.dump_stats(str(tmp_path / "123.prof"))
    rows = bench.product_functions(tmp_path, 123)
    assert rows and rows[0][0] == "zo_agent/core/step:agent_step"
    assert all(0.0 <= own <= total for _, own, total in rows)
    assert bench.product_functions(tmp_path, 999) == []


def test_a_profiled_run_profiles_every_node_from_iteration_0(
        monkeypatch: pytest.MonkeyPatch, domain: int, tmp_path) -> None:
    """Each of the nine processes leaves its profile, and the profiles name the nodes' own
    callbacks: the signal that starts the profiler is not the nodes' stack-dump signal,
    which had taken it over and left the bench's profile tables empty."""
    from zo_msgs_py import runtime

    assert bench.PROFILE_SIGNAL != runtime.STACK_SIGNAL
    monkeypatch.setattr(bench, "DOMAIN", domain)
    r = bench.launch(bench.DEFAULT_DOC, 60, profile=tmp_path)
    assert r["iterations"] == 60
    assert len(list(tmp_path.glob("*.prof"))) == 9
    split = bench.profile_split(tmp_path)
    assert split["node callbacks (Python)"] > 0.0
    names = {name for f in tmp_path.glob("*.prof")
             for name, _, _ in bench.product_functions(tmp_path, int(f.stem), top=50)}
    assert "zo_field/ros/hub:on_command" in names
    assert "zo_agent/ros/node:on_measurement" in names


def test_skeleton_refuses_a_bad_role() -> None:
    res = subprocess.run([sys.executable, "-m", "bench.skeleton", "agent_7", "10"],
                         capture_output=True, text=True, timeout=60,
                         env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"))
    assert res.returncode == 2
    assert "'agent_7'" in res.stderr


def test_a_scale_run_reports_its_cpu_and_tracking(monkeypatch: pytest.MonkeyPatch,
                                                  domain: int) -> None:
    """The scale table's run: forked nodes, a discovery server, and the quality columns
    taken from its own bag (which equals the simulator's run)."""
    monkeypatch.setattr(bench, "DOMAIN", domain)
    r = bench.launch(bench.scale_doc(1, 30), 30, per_process=2, sample_rss=True, fork=True,
                     discovery="server", quality=True)
    assert r["n"] == 7 and r["processes"] == 6 and r["iterations"] == 30
    assert r["run_cpu_s"] > 0.0 and r["rss_mib"]
    assert r["stall_restarts"] == 0 and r["held"] == 0  # a small start: nothing stalled
    assert r["start_retries"] == 0
    q = r["tracking"]
    assert q["equals_simulator"] is True
    assert q["iterations"] == 30 and q["min_pairwise_distance"] > 1.0
    assert "error_to_shape" in q and "in_shape_at" in q
    row = bench._scale_row("2", r, 30)
    assert row.startswith("| 7 | 2 | 6 |") and row.endswith("| yes |")


def test_a_lockstep_run_reports_each_process_over_its_middle(
        monkeypatch: pytest.MonkeyPatch, domain: int) -> None:
    """The default run with ``threads``: each of its nine processes' CPU, wake-ups and
    times scheduled per iteration, as the skeleton's, from /proc while it runs."""
    monkeypatch.setattr(bench, "DOMAIN", domain)
    per: dict[str, dict[str, float]] = {}
    r = bench.launch(bench.DEFAULT_DOC, 600, threads=per)
    assert r["iterations"] == 600
    assert set(per) == {"hub", "field", *(f"agent_{i}" for i in range(7))}
    for figures in per.values():
        assert figures["cpu_ms"] > 0.0 and figures["slices"] >= 0.9 * figures["wakeups"] > 0.0
        assert 0.0 <= figures["dds_ms"] <= figures["cpu_ms"]
    # The hub steps, integrates and records: it works more per iteration than an agent
    # does, and an iteration's CPU over the nine cannot exceed the cores' wall time (with
    # room for the window's own error).
    assert per["hub"]["cpu_ms"] > per["agent_0"]["cpu_ms"]
    assert sum(f["cpu_ms"] for f in per.values()) < (os.cpu_count() or 1) * 1e3 / r["ips"] * 1.5


def test_the_host_speed_probe_times_its_loop() -> None:
    """The probe printed beside the bench's figures: seconds of a fixed loop, best of N."""
    t = bench.host_speed(repeat=2)
    assert 0.0 < t < 60.0


def test_the_agent_step_benchmark_times_both_paths() -> None:
    rows = bench.agent_step_cost(repeat=1, number=3)
    assert [(d, m) for d, m, _, _ in rows] == [(2, 3), (2, 6), (3, 3), (3, 6)]
    assert all(fast > 0.0 and ref > 0.0 for _, _, fast, ref in rows)


def test_the_compile_benchmark_compiles_then_loads() -> None:
    """An empty cache compiles (seconds), the same cache then only loads."""
    import_s, compile_s, load_s = bench.step_compile_cost()
    assert 0.0 < import_s and 0.0 < load_s < compile_s


@pytest.mark.parametrize("way", ["spin_once", "until_timeout"])
def test_the_spin_benchmark_takes_every_message_either_way(monkeypatch: pytest.MonkeyPatch,
                                                           domain: int, way: str) -> None:
    from bench import spin

    monkeypatch.setattr(bench, "DOMAIN", domain)
    # measure() raises unless the subscriber took all 15 × 200 messages.
    us = spin.measure(way, bench._env())
    assert 0.0 < us < 10_000.0  # µs per message: some CPU, and not absurd


def test_the_idle_benchmark_measures_every_case(monkeypatch: pytest.MonkeyPatch,
                                                domain: int) -> None:
    from bench import spin

    monkeypatch.setattr(bench, "DOMAIN", domain)
    rows = spin.idle_process(bench._env(), seconds=1.0)
    assert [(t, hz) for t, hz, _ in rows] == list(spin.IDLE_CASES)
    assert all(ms > 0.0 for _, _, ms in rows)


def test_a_failed_run_keeps_its_logs_and_status(tmp_path) -> None:
    folder = tmp_path / "b"
    (folder / "logs").mkdir(parents=True)
    (folder / "logs" / "hub.log").write_text("waiting for: /agent_3/agent\n")
    (folder / STATUS_FILE).write_text('{"event": "waiting"}\n')
    kept = bench._keep_failed(folder)
    try:
        assert (kept / "logs" / "hub.log").read_text() == "waiting for: /agent_3/agent\n"
        assert (kept / STATUS_FILE).read_text() == '{"event": "waiting"}\n'
        assert not (kept / "pids.json").exists()  # none written: none copied
    finally:
        shutil.rmtree(kept)


def test_a_run_past_its_time_is_stopped_and_says_how_far_it_got(
        monkeypatch: pytest.MonkeyPatch, domain: int) -> None:
    """``run_timeout``, which bounds the 127-agent row: the launcher is interrupted, and the
    failure carries the start-up and the last iteration reported, which the row shows."""
    monkeypatch.setattr(bench, "DOMAIN", domain)
    with pytest.raises(bench.RunFailed, match="stopped after 25 s") as failed:
        bench.launch(bench.DEFAULT_DOC, 10**6, run_timeout=25.0)
    exc = failed.value
    assert exc.ready == 7 and exc.started is not None and 0.0 < exc.started < 25.0
    assert exc.k is not None and exc.k > 0
    row = bench._failed_row(exc, 7, 10**6)
    assert exc.limit == 25.0
    assert row == (f"started in {exc.started:.1f} s, then reached iteration {exc.k} of "
                   "1000000 within 25 s in all")
    assert bench._failed_row(bench.RunFailed("no", 5), 7, 200) == (
        f"did not start: 5 of 7 agents matched every endpoint within "
        f"{bench.SCALE_STARTUP:.0f} s")
    assert bench._failed_row(bench.RunFailed("no", 7, waited=2), 7, 200) == (
        f"did not start: 7 of 7 agents matched every endpoint within "
        f"{bench.SCALE_STARTUP:.0f} s; the hub still waited for 2 nodes (not ready or not "
        "heard)")
    # The field not ready, one agent silent and one neither: three nodes waited for.
    assert bench._waited_for({"unready": ["/field", "/agent_1/agent"],
                              "silent": ["/agent_1/agent", "/agent_2/agent"]}) == 3
    assert bench._waited_for(None) == 0


@pytest.mark.parametrize("how", ["server", "localhost"])
def test_the_participants_benchmark_samples_forked_idle_participants(domain: int,
                                                                    how: str) -> None:
    res = subprocess.run([sys.executable, "-m", "bench.participants", "3", "--seconds", "10",
                          "--endpoints", "2", "--discovery", how, "--domain", str(domain)],
                         capture_output=True, text=True, timeout=120,
                         env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"))
    assert res.returncode == 0, res.stderr
    rows = [dict(kv.split("=") for kv in line.split()[1:]) for line in res.stdout.splitlines()
            if line.startswith("PARTICIPANTS ") and " t=" in line]
    spans = [tuple(float(t) for t in r["t"].split("-")) for r in rows]
    assert spans and all(a < b for a, b in spans) and spans[-1][1] >= 5.0
    assert all(prev[1] == nxt[0] for prev, nxt in itertools.pairwise(spans))
    assert rows[-1]["ready"] == "3"  # every forked participant created its node
    assert float(rows[0]["cores"]) > 0.0  # three participants starting cost some CPU
    summary = [line for line in res.stdout.splitlines() if "busy_until=" in line]
    assert len(summary) == 1 and float(summary[0].split("cpu_s=")[1].split()[0]) >= 0.0


def test_settling_sums_the_busy_windows() -> None:
    from bench.participants import settling

    rows = [{"t0": 0.0, "t": 5.0, "cores": 1.0}, {"t0": 5.0, "t": 15.0, "cores": 0.5},
            {"t0": 15.0, "t": 20.0, "cores": 0.01}, {"t0": 20.0, "t": 25.0, "cores": 0.2},
            {"t0": 25.0, "t": 30.0, "cores": 0.0}]
    assert settling(rows) == (25.0, pytest.approx(5.0 + 5.0 + 0.05 + 1.0))
    assert settling(rows[2:3]) == (0.0, 0.0)


def test_the_participants_benchmark_refuses_bad_arguments() -> None:
    res = subprocess.run([sys.executable, "-m", "bench.participants", "0"],
                         capture_output=True, text=True, timeout=60,
                         env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"))
    assert res.returncode == 2
    assert "N must be at least 1, got 0" in res.stderr


def test_a_scale_run_that_differs_from_the_simulator_says_whether_agents_were_held() -> None:
    assert bench._equality(True, 0) == "yes"
    assert bench._equality(False, 3) == "**no**: 3 agent-iterations held"
    assert bench._equality(False, 0) == "**no**"  # differs with every command on time: a bug


def test_the_ratio_benchmark_prints_the_rates_over_the_turns_and_the_ratios(
        monkeypatch: pytest.MonkeyPatch, domain: int, capsys: pytest.CaptureFixture[str]) -> None:
    """``python -m bench.ratio``: goal 1 alone, the lockstep and both graphs run for real,
    at once, taking turns; nothing checks a speed, only that there are cycles of turns in
    the span in which all three stepped, and the three rates."""
    from bench import ratio

    monkeypatch.setattr(bench, "DOMAIN", domain)  # and the next two, one per graph
    assert ratio.main(["1", "600"]) == 0
    out = capsys.readouterr().out
    rates = re.search(r"run 1: over their turns lockstep ([\d.]+) it/s, skeleton ([\d.]+), "
                      r"essential ([\d.]+)", out)
    assert rates is not None, out
    assert all(float(v) > 0 for v in rates.groups())
    cycles = re.search(r"lockstep/skeleton: \d\.\d\d \(quartiles \d\.\d\d-\d\.\d\d, (\d+) cycles\)",
                       out)
    assert cycles is not None and int(cycles.group(1)) >= 3, out


@pytest.mark.parametrize("args", [["x"], ["0"], ["3", "5"]])
def test_the_ratio_benchmark_refuses_bad_arguments(args: list[str],
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    from bench import ratio

    assert ratio.main(args) == 2
    assert str(args[0]) in capsys.readouterr().err
