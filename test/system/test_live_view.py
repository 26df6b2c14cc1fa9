"""The live view: a WebSocket client speaking the Foxglove SDK's protocol (subprotocol
``foxglove.sdk.v1``) sees the running run: channels advertised, a pose decoded."""

from __future__ import annotations

import json
import re
import signal
import struct

import numpy as np
from websockets.sync.client import connect

from zo_msgs_py import convert, topics

from .conftest import wait_for

#: Foxglove WebSocket protocol: binary server message "message data" (opcode 1).
MESSAGE_DATA = 0x01


def test_foxglove_client_subscribes_and_decodes_a_live_pose(launched) -> None:
    run = launched("--iterations", "1000000", "--foxglove", "0", "--no-report", name="live")
    hub_log = run.folder / "logs" / "hub.log"
    url_re = re.compile(r"foxglove websocket on (ws://127\.0\.0\.1:\d+)")
    wait_for(lambda: hub_log.exists() and url_re.search(hub_log.read_text()) is not None, 60,
             "the live view to start")
    url = url_re.search(hub_log.read_text()).group(1)  # type: ignore[union-attr]
    wait_for(lambda: run.iteration() >= 5, 60, "the run to start")
    with connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=20) as ws:
        channels: dict[str, dict] = {}
        while topics.pose(0) not in channels:
            msg = ws.recv(timeout=20)
            if isinstance(msg, str):
                data = json.loads(msg)
                if data.get("op") == "advertise":
                    channels.update({c["topic"]: c for c in data["channels"]})
        pose = channels[topics.pose(0)]
        assert (pose["encoding"], pose["schemaName"], pose["schemaEncoding"]) == (
            "cdr", topics.POSE_TYPE, "ros2msg")
        assert "geometry_msgs/Point point" in pose["schema"]
        assert {topics.MARKERS, topics.measurement(3), topics.telemetry(6)} <= set(channels)
        ws.send(json.dumps({"op": "subscribe",
                            "subscriptions": [{"id": 7, "channelId": pose["id"]}]}))
        ks = []
        while len(ks) < 3:
            msg = ws.recv(timeout=20)
            if isinstance(msg, bytes) and msg[0] == MESSAGE_DATA:
                sub_id, _log_time = struct.unpack_from("<IQ", msg, 1)
                assert sub_id == 7
                k, x = convert.decode_point(msg[13:], 2, convert.dt_nanoseconds(0.1))
                assert np.all(np.isfinite(x)) and np.all(np.abs(x) < 100)
                ks.append(k)
    assert ks == sorted(ks) and ks[0] >= 5  # live: the poses of the iterations under way
    run.proc.send_signal(signal.SIGINT)
    assert run.wait(timeout=60) == 130, run.output
