"""Node plumbing without DDS: the fault injection of the tests and the rogue-publisher watch."""

from __future__ import annotations

import pytest

from zo_msgs_py import runtime


def test_the_injected_deafness_names_agents_and_refuses_junk(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(runtime.FAULT_DEAF, raising=False)
    monkeypatch.delenv(runtime.FAULT_DEAF_CATCH_UP, raising=False)
    assert runtime.injected_deafness(3) is None
    monkeypatch.setenv(runtime.FAULT_DEAF, "1, 3")
    assert runtime.injected_deafness(3) == runtime.injected_deafness(1) == runtime.FAULT_DEAF
    assert runtime.injected_deafness(2) is None
    assert runtime.injected_deafness(3, catch_up=True) is None  # a replacement hears
    monkeypatch.setenv(runtime.FAULT_DEAF_CATCH_UP, "3")
    # ... unless made deaf too
    assert runtime.injected_deafness(3, catch_up=True) == runtime.FAULT_DEAF_CATCH_UP
    monkeypatch.setenv(runtime.FAULT_DEAF_CATCH_UP, "x")
    with pytest.raises(ValueError, match=r"ZO_FAULT_DEAF_CATCH_UP.*'x'"):
        runtime.injected_deafness(3, catch_up=True)
    monkeypatch.setenv(runtime.FAULT_DEAF, "three")
    with pytest.raises(ValueError, match=r"ZO_FAULT_DEAF_AGENTS.*'three'"):
        runtime.injected_deafness(3)


class _Info:
    """A publisher's TopicEndpointInfo: its node and its GUID (participant prefix first)."""

    def __init__(self, name: str, namespace: str = "/agent_3", participant: int = 1) -> None:
        self.node_name, self.node_namespace = name, namespace
        self.endpoint_gid = [participant] * 12 + [0, 0, 1, 3]


class _Graph:
    """Stands in for a node's view of the graph: the publishers of each topic."""

    def __init__(self) -> None:
        self.pubs: dict[str, list[_Info]] = {}

    def count_publishers(self, topic: str) -> int:
        return len(self.pubs.get(topic, []))

    def get_publishers_info_by_topic(self, topic: str) -> list[_Info]:
        return self.pubs.get(topic, [])


@pytest.mark.parametrize("extra", [_Info(runtime.UNKNOWN_NODE, runtime.UNKNOWN_NODE, 2),
                                   _Info("agent", participant=2)], ids=["stale", "restarted"])
def test_a_second_publisher_of_the_same_node_or_none_is_flagged_only_after_the_grace(
        monkeypatch: pytest.MonkeyPatch, extra: _Info) -> None:
    now = [100.0]
    monkeypatch.setattr(runtime.time, "monotonic", lambda: now[0])
    graph = _Graph()
    watch = runtime.PublisherWatch(graph, ["/agent_3/cmd_vel"])  # type: ignore[arg-type]
    graph.pubs["/agent_3/cmd_vel"] = [_Info("agent"), extra]
    assert watch.check() == []
    now[0] += runtime.STALE_GRACE - 1.0
    assert watch.check() == []
    now[0] += 2.0
    flagged = watch.check()
    assert [t for t, _ in flagged] == ["/agent_3/cmd_vel"] and "2 publishers" in flagged[0][1]


@pytest.mark.parametrize("extra", [_Info("rogue", "/", 2), _Info("agent")],
                         ids=["another node", "the same participant"])
def test_a_publisher_of_another_node_or_a_second_of_the_same_is_flagged_at_once(
        extra: _Info) -> None:
    graph = _Graph()
    watch = runtime.PublisherWatch(graph, ["/agent_3/cmd_vel"])  # type: ignore[arg-type]
    graph.pubs["/agent_3/cmd_vel"] = [_Info("agent"), extra]
    assert [t for t, _ in watch.check()] == ["/agent_3/cmd_vel"]
    graph.pubs["/agent_3/cmd_vel"] = [_Info("agent")]  # gone: cleared
    assert watch.check() == [] and watch.flagged == set()
