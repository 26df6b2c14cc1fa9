"""The field node's answers, on a real FieldNode (no peers): its publishers are recorded."""

from __future__ import annotations

import math
import os
from collections.abc import Iterator

import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter

from zo_field.ros.field_node import FieldNode
from zo_field.world import scenario
from zo_msgs_py import convert, topics

SC = scenario.load(scenario.builtin("default"))
DT_NS = convert.dt_nanoseconds(SC.dt)
GROUND_TRUTH = {topics.FIELD_MINIMISER, topics.FIELD_MIN_VALUE}


@pytest.fixture
def field() -> Iterator[tuple[FieldNode, list[tuple[str, bytes]]]]:
    """A field node whose every publish is recorded, in order, as (topic, CDR bytes)."""
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=221 - os.getpid() % 10)
    node = FieldNode(context=ctx, parameter_overrides=[
        Parameter("scenario", value=str(scenario.builtin("default")))])
    sent: list[tuple[str, bytes]] = []
    for pub in node.publishers:
        pub.publish = lambda data, topic=pub.topic_name: sent.append((topic, data))  # type: ignore[method-assign]
    yield node, sent
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)


def _pose(i: int, k: int) -> bytes:
    return convert.encode_point(np.asarray(SC.initial[i], dtype=np.float64), k, DT_NS)


def test_each_pose_is_answered_and_the_ground_truth_follows_the_last(
        field: tuple[FieldNode, list[tuple[str, bytes]]]) -> None:
    node, sent = field
    for k in (0, 1):
        for i in range(SC.n):
            node.on_pose(i, _pose(i, k))
            node.on_pose(i, _pose(i, k))  # a duplicate: not answered again
    topics_sent = [t for t, _ in sent]
    per_k = [*(topics.measurement(i) for i in range(SC.n)), *sorted(GROUND_TRUTH)]
    assert sorted(topics_sent[:SC.n + 2]) == sorted(per_k)
    # The ground truth comes after every measurement of its iteration, not amid them.
    assert set(topics_sent[SC.n:SC.n + 2]) == GROUND_TRUTH
    assert len(sent) == 2 * (SC.n + 2)
    for i, (topic, data) in enumerate(sent[:SC.n]):
        k, y = convert.decode_measurement(data, DT_NS)
        assert (topic, k) == (topics.measurement(i), 0)
        assert y == SC.field.value(np.asarray(SC.initial[i], dtype=np.float64), 0)[0]
    gt = dict(sent[SC.n:SC.n + 2])
    k, x_star = convert.decode_point(gt[topics.FIELD_MINIMISER], SC.dimension, DT_NS)
    assert k == 0 and np.array_equal(x_star, SC.field.minimiser(0))
    assert convert.decode_scalar(gt[topics.FIELD_MIN_VALUE], DT_NS) == (0, SC.field.min_value(0))


def test_ground_truth_of_an_iteration_missing_a_pose_goes_out_with_the_next(
        field: tuple[FieldNode, list[tuple[str, bytes]]]) -> None:
    node, sent = field
    for i in range(SC.n - 1):  # agent n-1's pose of 0 never comes
        node.on_pose(i, _pose(i, 0))
    assert not GROUND_TRUTH & {t for t, _ in sent}
    node.on_pose(0, _pose(0, 1))
    after = [t for t, _ in sent[SC.n - 1:]]
    assert set(after[:2]) == GROUND_TRUTH and after[2] == topics.measurement(0)
    assert all(convert.decode_point(d, SC.dimension, DT_NS)[0] == 0
               for t, d in sent if t == topics.FIELD_MINIMISER)


def test_a_refused_pose_is_not_answered(
        field: tuple[FieldNode, list[tuple[str, bytes]]]) -> None:
    node, sent = field
    node.on_pose(2, convert.encode_point(np.array([math.nan, 0.0]), 0, DT_NS))
    node.on_pose(2, b"\x00\x01")
    assert sent == [] and node.refusals.count == 2
