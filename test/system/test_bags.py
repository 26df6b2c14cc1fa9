"""Working with recorded runs: info, recover, report, verify, replay.

One real distributed run (real processes, real DDS) is recorded once for the module.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import TwistStamped
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader, breakup_chunk
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys import Stores, get_typestore

from zo_field import sim
from zo_field.analysis import report
from zo_field.bag import tools as bagtools
from zo_field.bag.recorder import BAG_FILE, SCENARIO_ATTACHMENT, Recorder, read_attachments, recover
from zo_field.world import scenario
from zo_msgs_py import convert, topics

from .conftest import wait_for

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
K = 120
DEFAULT = scenario.load(scenario.builtin("default"))


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    runs = tmp_path_factory.mktemp("runs")
    domain = 170 + os.getpid() % 40
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    out = subprocess.run([sys.executable, "-m", "zo_field.launch", "--runs-dir", str(runs),
                          "--iterations", str(K), "--domain-id", str(domain)],
                         env=env, capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stdout + out.stderr
    return runs / "default" / "bag"


def test_info_gives_the_known_counts(recorded: Path) -> None:
    facts = bagtools.info(recorded)
    assert facts["iterations"] == K and facts["project_bag"]
    assert facts["faults"] == []
    for i in range(DEFAULT.n):
        a = facts["agents"][str(i)]
        assert (a["pose"], a["measurement"], a["proximity"], a["cmd_vel"], a["telemetry"]) == \
            (K + 1, K + 1, K, K, K)
    assert facts["topics"]["/clock"] == {"type": "rosgraph_msgs/msg/Clock", "count": K + 1}
    text = bagtools.format_info(facts)
    assert "iterations: 120" in text and "/agent_6/telemetry" in text


def test_a_run_bag_is_indexed_compressed_and_time_ordered(recorded: Path) -> None:
    with (recorded / BAG_FILE).open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        raw = sum(c.uncompressed_size for c in summary.chunk_indexes)
        packed = sum(c.compressed_size for c in summary.chunk_indexes)
        assert raw / packed > 2.5, raw / packed  # 3.4 on the default scenario
        times = [m.log_time for _, _, m in reader.iter_messages(log_time_order=True)]
        assert times == sorted(times) and len(times) == summary.statistics.message_count
        hashes = {c.metadata.get("topic_type_hash", "") for c in summary.channels.values()}
        assert all(h.startswith("RIHS01_") for h in hashes)
        assert "rosbag2" in {m.name for m in reader.iter_metadata()}
    with AnyReader([recorded], default_typestore=TYPESTORE) as r:
        assert sum(1 for _ in r.messages()) == len(times)
        assert {topics.ROSOUT, topics.PARAMETER_EVENTS} <= {c.topic for c in r.connections}
        rosout = [c for c in r.connections if c.topic == topics.ROSOUT]
        names = {r.deserialize(raw, c.msgtype).name for c, _, raw in r.messages(rosout)}
    assert {"hub", "field", "agent_0.agent"} <= names  # every node's log is in the bag


def test_info_reads_any_rosbag2_mcap_bag(tmp_path: Path) -> None:
    from rosbags.typesys.stores.ros2_jazzy import std_msgs__msg__String as String
    bag = tmp_path / "foreign"
    with RosbagsWriter(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        con = w.add_connection("/chatter", String.__msgtype__, typestore=TYPESTORE)
        for t in range(5):
            data = TYPESTORE.serialize_cdr(String(data=f"hi {t}"), String.__msgtype__)
            w.write(con, 1_000 + t, data)
    facts = bagtools.info(bag)
    assert facts["topics"] == {"/chatter": {"type": "std_msgs/msg/String", "count": 5}}
    assert not facts["project_bag"] and "iterations" not in facts


def _chunk_ends(bag: Path) -> list[tuple[int, int]]:
    """(end offset, messages) of every chunk of a bag, in file order."""
    with (bag / BAG_FILE).open("rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        index = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
        f.seek(0)
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    counts = [sum(isinstance(r, McapMessage) for r in breakup_chunk(c)) for c in chunks]
    return [(c.chunk_start_offset + c.chunk_length, n) for c, n in zip(index, counts,
                                                                       strict=True)]


def test_recover_a_truncated_real_bag(recorded: Path, tmp_path: Path) -> None:
    """A cut keeps every message of every chunk that ends before it, and nothing else."""
    data = (recorded / BAG_FILE).read_bytes()
    with AnyReader([recorded], default_typestore=TYPESTORE) as r:
        total = sum(1 for _ in r.messages())
    ends = _chunk_ends(recorded)
    assert sum(n for _, n in ends) == total and len(ends) >= 4
    kept = []
    for frac in (0.2, 0.5, 0.9):
        src = tmp_path / f"cut{frac}"
        src.mkdir()
        cut = int(len(data) * frac)
        (src / BAG_FILE).write_bytes(data[:cut])  # no metadata.yaml
        got = recover(src, tmp_path / f"rec{frac}")
        assert got.truncated
        assert got.messages == sum(n for end, n in ends if end <= cut), frac
        with AnyReader([tmp_path / f"rec{frac}"], default_typestore=TYPESTORE) as r:
            assert sum(1 for _ in r.messages()) == got.messages
        assert SCENARIO_ATTACHMENT in read_attachments(tmp_path / f"rec{frac}")
        kept.append(got.messages)
    # The end of the file is its summary (indexes, statistics), which a cut may lose alone.
    assert kept == sorted(kept) and 0.5 * total <= kept[-1] <= total
    out = subprocess.run([sys.executable, "-m", "zo_field.bag.tools", "recover",
                          str(tmp_path / "cut0.5"), "--out", str(tmp_path / "cli")],
                         capture_output=True, text=True)
    assert out.returncode == 0 and f"kept {kept[1]} messages" in out.stdout


def test_report_makes_every_figure_and_agrees_with_the_simulator(recorded: Path,
                                                                  tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "zo_field.analysis.report", str(recorded), "--out",
                          str(tmp_path / "rep")], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    for name in report.FIGURES:
        data = (tmp_path / "rep" / name).read_bytes()
        assert data[:4] == b"\x89PNG" and len(data) > 10_000, name
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "| bound violations | 0 | agent-iterations whose" in md
    for metric in report.DEFINITIONS:  # every metric defined
        assert f"| {metric} |" in md, metric
    # Provenance: the run's (stored in the bag by the hub) and the report's own.
    assert "| run: git_commit |" in md and "| run: rmw | rmw_fastrtps_cpp |" in md
    assert "| run: executor | events |" in md and "| report: version.numpy |" in md
    assert "| run: scheduling | batch |" in md
    assert "| scenario, seed | default, 0 |" in md
    page = (tmp_path / "rep" / "report.html").read_text()
    assert page.count("data:image/png;base64,") == len(report.FIGURES)
    assert "steady mean f − f*" in page and "Provenance" in page
    import json
    got = json.loads((tmp_path / "rep" / "summary.json").read_text())
    ref = sim.metrics(sim.simulate(DEFAULT, iterations=K), DEFAULT)
    for key in ("mean_error", "max_error", "mean_centroid_distance", "min_pairwise_distance",
                "mean_potential"):
        assert got[key] == pytest.approx(ref[key], rel=1e-9, abs=1e-9), key
    assert got["formed_at"] == ref["formed_at"]


def _altered_copy(src: Path, dst: Path, agent: int, iteration: int) -> None:
    """Copy a bag, changing one recorded command."""
    rec = Recorder(dst, attachments=read_attachments(src))
    target = topics.command(agent)
    with (src / BAG_FILE).open("rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            rec.add_topic(channel.topic, schema.name)
            data = message.data
            if channel.topic == target:
                msg = deserialize_message(data, TwistStamped)
                if msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == iteration * 10**8:
                    msg.twist.linear.x += 1e-6
                    data = serialize_message(msg)
            rec.write(channel.topic, data, message.log_time, message.publish_time)
    rec.close()


def _copy_without(src: Path, dst: Path, topic: str, iteration: int,
                  custom_data: dict[str, str]) -> None:
    """Copy a bag without one message of ``topic`` at ``iteration``, closed with
    ``custom_data`` (as the hub closes an interrupted run)."""
    rec = Recorder(dst, attachments=read_attachments(src))
    with (src / BAG_FILE).open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            rec.add_topic(channel.topic, schema.name)
            if channel.topic == topic and convert.decode_scalar(
                    message.data, convert.dt_nanoseconds(DEFAULT.dt))[0] == iteration:
                continue
            rec.write(channel.topic, message.data, message.log_time, message.publish_time)
    rec.close(custom_data)


def test_verify_leaves_the_cut_iteration_of_an_interrupted_bag_unchecked(recorded: Path,
                                                                         tmp_path: Path) -> None:
    last = K - 1
    users = 1 + len(DEFAULT.formation.neighbours[1])  # agent 1 and its neighbours read it
    _copy_without(recorded, tmp_path / "cut", topics.measurement(1), last,
                  {"interrupted": "true"})
    checked, bad = bagtools.verify(tmp_path / "cut")
    assert bad == [] and checked == K * DEFAULT.n - users
    _copy_without(recorded, tmp_path / "whole", topics.measurement(1), last, {})
    _, bad = bagtools.verify(tmp_path / "whole")  # a finished run must hold every input
    assert len(bad) == users and all(m.iteration == last for m in bad)
    assert "inputs are not all in the bag" in bad[0].detail
    _copy_without(recorded, tmp_path / "early", topics.measurement(1), last - 5,
                  {"interrupted": "true"})
    _, bad = bagtools.verify(tmp_path / "early")  # before the cut, missing inputs count
    assert len(bad) == users and all(m.iteration == last - 5 for m in bad)


def test_verify_passes_on_a_real_run_and_names_an_altered_command(recorded: Path,
                                                                  tmp_path: Path) -> None:
    checked, bad = bagtools.verify(recorded)
    assert checked == K * DEFAULT.n and bad == []
    _altered_copy(recorded, tmp_path / "altered", agent=2, iteration=57)
    out = subprocess.run([sys.executable, "-c", "import sys; from zo_field.bag.tools import "
                          "verify_main; sys.exit(verify_main())", str(tmp_path / "altered")],
                         capture_output=True, text=True)
    assert out.returncode == 1, out.stdout
    assert "MISMATCH agent 2, iteration 57" in out.stdout
    assert out.stdout.count("MISMATCH") == 1


class _Probe:
    """A node in this process on its own domain, to hear what a zo-replay publishes."""

    def __init__(self, domain: int, name: str) -> None:
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.domain = domain
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = Node(name, context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)

    def replay(self, bag: Path, *args: str, linger: float = 0.0) -> dict:  # type: ignore[type-arg]
        """Run ``zo-replay BAG ARGS --json`` while spinning; its JSON report."""
        import json
        env = dict(os.environ, ROS_DOMAIN_ID=str(self.domain))
        proc = subprocess.Popen([sys.executable, "-m", "zo_field.bag.replay", str(bag), *args,
                                 "--json"], env=env, stdout=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 60
            while proc.poll() is None and time.monotonic() < deadline:
                self.ex.spin_once(timeout_sec=0.01)
            end = time.monotonic() + linger
            while time.monotonic() < end:
                self.ex.spin_once(timeout_sec=0.01)
            assert proc.wait(timeout=10) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
            self.node.destroy_node()
            rclpy.try_shutdown(context=self.ctx)
        return json.loads(proc.stdout.read() if proc.stdout else "{}")  # type: ignore[no-any-return]


def test_replay_delivers_every_message_in_order_on_time(recorded: Path) -> None:
    probe = _Probe(215 + os.getpid() % 15, "replay_probe")
    node = probe.node
    got: list[tuple[float, int]] = []
    clocks: list[int] = []
    from geometry_msgs.msg import PointStamped
    from rosgraph_msgs.msg import Clock
    node.create_subscription(PointStamped, topics.pose(3), lambda m: got.append(
        (time.monotonic(), m.header.stamp.sec * 10**9 + m.header.stamp.nanosec)), 16)
    node.create_subscription(Clock, topics.CLOCK, lambda m: clocks.append(
        m.clock.sec * 10**9 + m.clock.nanosec), 16)
    # Like ros2 bag play: the recorded /clock (the run's simulated time) is replayed too.
    rep = probe.replay(recorded, linger=1.0)
    assert rep["sent"][topics.pose(3)] == K + 1
    assert [s for _, s in got] == [k * 10**8 for k in range(K + 1)]  # all, in order
    assert clocks == [k * 10**8 for k in range(K + 1)]
    # Timing: arrival gaps follow the recorded gaps.
    with AnyReader([recorded], default_typestore=TYPESTORE) as r:
        con = [c for c in r.connections if c.topic == topics.pose(3)]
        rec_t = np.array([t for _, t, _ in r.messages(connections=con)]) / 1e9
    arr = np.array([t for t, _ in got])
    err = np.abs(np.diff(arr) - np.diff(rec_t))
    assert np.median(err) < 0.005 and np.max(err) < 0.1, (np.median(err), np.max(err))
    assert rep["max_late_s"] < 0.1


def _set_parameter(domain: int, node: str, name: str, value: float) -> None:
    """``ros2 param set NODE NAME VALUE``, through the node's set_parameters service."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    client_node = Node("param_setter", context=ctx)
    try:
        cli = client_node.create_client(SetParameters, f"{node}/set_parameters")
        assert cli.wait_for_service(timeout_sec=30), "no set_parameters service"
        req = SetParameters.Request()
        req.parameters = [Parameter(name, value=value).to_parameter_msg()]
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(client_node)
        future = cli.call_async(req)
        ex.spin_until_future_complete(future, timeout_sec=30)
        assert future.result() is not None and future.result().results[0].successful
        ex.shutdown()
    finally:
        client_node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_a_run_time_parameter_change_is_recorded_and_verify_names_it(launched,
                                                                       tmp_path: Path) -> None:
    run = launched("--iterations", "1000000", name="param")
    wait_for(lambda: run.iteration() >= 30, 90, "iteration 30")
    _set_parameter(run.domain, topics.agent_node_fqn(3), "c", 5.0)
    k_set = run.iteration()
    wait_for(lambda: run.iteration() >= k_set + 60, 90, "60 more iterations")
    run.proc.send_signal(signal.SIGINT)
    assert run.wait(timeout=60) == 130, run.output
    bag = run.folder / "bag"
    _, rec = bagtools.load_run(bag)
    change = [c for c in rec.parameter_changes if c.node == "/agent_3/agent"]
    assert [(c.name, c.value) for c in change] == [("c", 5.0)]
    assert change[0].iteration >= 30
    checked, bad = bagtools.verify(bag)  # explained by the change: every command matches
    assert checked > 90 * DEFAULT.n and bad == [], bad[:3]
    _altered_copy(bag, tmp_path / "altered", agent=3, iteration=change[0].iteration + 20)
    _, bad = bagtools.verify(tmp_path / "altered")
    assert len(bad) == 1 and "c = 5.0 at iteration" in bad[0].detail, bad


def test_replay_takes_ros2_bag_play_flags(recorded: Path) -> None:
    """--start-offset, --playback-duration, --topics, --exclude-topics and --clock HZ."""
    probe = _Probe(200 + os.getpid() % 10, "replay_flags_probe")
    node = probe.node
    from rosgraph_msgs.msg import Clock
    clocks: list[int] = []
    node.create_subscription(Clock, topics.CLOCK, lambda m: clocks.append(
        m.clock.sec * 10**9 + m.clock.nanosec), 16)
    with AnyReader([recorded], default_typestore=TYPESTORE) as r:
        start = r.start_time
        con = [c for c in r.connections if c.topic == topics.pose(0)]
        poses = [t for _, t, _ in r.messages(connections=con)]
    offset = (poses[0] - start) / 1e9 + 0.1  # the bag starts before the run: skip to it
    # Up to 1 s of the run's K iterations, which take 0.6 s at 200 it/s.
    duration = round(min(1.0, (poses[-1] - poses[0]) / 1e9 - 0.2), 3)
    window = (start + offset * 1e9, start + (offset + duration) * 1e9)
    rep = probe.replay(recorded, "-r", "1", "--start-offset", str(offset),
                       "--playback-duration", str(duration), "--topics", topics.pose(0),
                       topics.pose(1), "--exclude-topics", topics.pose(1), "--clock", "20")
    assert set(rep["sent"]) == {topics.pose(0), topics.CLOCK}
    in_window = sum(1 for t in poses if window[0] <= t <= window[1])
    assert in_window > 10 and abs(rep["sent"][topics.pose(0)] - in_window) <= 1
    assert 0.5 * 20 * duration <= rep["sent"][topics.CLOCK] <= 1.25 * 20 * duration + 1
    # The generated clock carries the playback time: the recorded receive times, in order.
    assert clocks and clocks == sorted(clocks)
    assert window[0] - 1e8 <= clocks[0] and clocks[-1] <= window[1] + 1e8
