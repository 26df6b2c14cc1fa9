"""The live view: a run's topics served over the Foxglove WebSocket protocol.

``zo-launch --foxglove [PORT]`` makes the hub serve, on ``ws://127.0.0.1:PORT`` (localhost
only, like the run's DDS traffic), every topic it records, as it records it: the raw CDR
bytes with ``ros2msg`` schemas, exactly as in the bag, so Foxglove's 3D panel (``/markers``)
and plot panels (``/agent_i/measurement.temperature``, ``/agent_i/telemetry``) show the
running formation. Open Foxglove, "Open connection", Foxglove WebSocket, that URL; the
layout ``docs/zo_formation.foxglove.json`` arranges the panels. The hub already receives
every topic, so the view adds no DDS traffic.

Uses ``foxglove-sdk``; imports no rclpy.
"""

from __future__ import annotations

import foxglove

from zo_field.bag.recorder import message_definition

#: The port ``--foxglove`` serves on when none is given (Foxglove's default).
DEFAULT_PORT = 8765


class LiveView:
    """A Foxglove WebSocket server with one channel per recorded topic.

    Args:
        port: TCP port on 127.0.0.1; 0 lets the system choose (see :attr:`port`).
        name: Server name shown in Foxglove.
    """

    def __init__(self, port: int, name: str) -> None:
        self.server = foxglove.start_server(name=name, host="127.0.0.1", port=port)
        self.channels: dict[str, foxglove.Channel] = {}

    @property
    def port(self) -> int:
        return int(self.server.port)

    def add_topic(self, topic: str, msgtype: str) -> None:
        if topic in self.channels:
            return
        text, type_hash = message_definition(msgtype)
        schema = foxglove.Schema(name=msgtype, encoding="ros2msg", data=text.encode())
        self.channels[topic] = foxglove.Channel(topic, schema=schema, message_encoding="cdr",
                                                metadata={"topic_type_hash": type_hash})

    def log(self, topic: str, data: bytes, log_time_ns: int) -> None:
        channel = self.channels.get(topic)
        if channel is not None:
            channel.log(data, log_time=log_time_ns)

    def close(self) -> None:
        for channel in self.channels.values():
            channel.close()
        self.server.stop()
