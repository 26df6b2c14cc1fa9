"""The lockstep codecs' struct CDR (``zo_msgs_py.convert``) against rosbags' typestore, the
reference it replaces on the hot path: every encoder writes the bytes the typestore writes
for the same message, and every decoder reads what the typestore reads, from valid bytes
(either endianness) and from damaged ones, where both must refuse or both agree."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zo_msgs_py import convert, topics

TS = convert.TYPESTORE
T = TS.types
NS = convert.dt_nanoseconds(0.1)
DT = 0.1
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
anyfloat = st.floats(width=64)
frames = st.sampled_from(["world", "agent_0", "agent_12", "", "a", "abc", "ab", "αβ"])


def _stamp(k: int) -> Any:
    sec, nanosec = divmod(k * NS, 10**9)
    return T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def _header(k: int, frame: str) -> Any:
    return T["std_msgs/msg/Header"](stamp=_stamp(k), frame_id=frame)


def _point(x: float, y: float, z: float) -> Any:
    return T["geometry_msgs/msg/Point"](x=x, y=y, z=z)


def _vector(x: float, y: float, z: float) -> Any:
    return T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def _cdr(msg: Any, little_endian: bool = True) -> bytes:
    return bytes(TS.serialize_cdr(msg, msg.__msgtype__, little_endian=little_endian))


def _pose_array(k: int, frame: str, rows: list[list[float]]) -> Any:
    identity = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    return T[topics.PROXIMITY_TYPE](header=_header(k, frame), poses=[
        T["geometry_msgs/msg/Pose"](position=_point(*r, *[0.0] * (3 - len(r))),
                                    orientation=identity) for r in rows])


# -- encoders: the typestore's bytes ------------------------------------------------------

@given(k=st.integers(0, 10**9), d=st.sampled_from([2, 3]), frame=frames, data=st.data())
def test_point_scalar_command_and_clock_bytes_are_the_typestores(
        k: int, d: int, frame: str, data: st.DataObject) -> None:
    x = data.draw(st.lists(anyfloat, min_size=d, max_size=d))
    xyz = [*x, *([0.0] if d == 2 else [])]
    assert convert.encode_point(np.array(x), k, NS, frame) == _cdr(
        T[topics.POSE_TYPE](header=_header(k, frame), point=_point(*xyz)))
    y = data.draw(anyfloat)
    assert convert.encode_scalar(y, k, NS, frame) == _cdr(T[topics.MEASUREMENT_TYPE](
        header=_header(k, frame), temperature=y, variance=0.0))
    assert convert.encode_no_reading(k, NS) == _cdr(T[topics.MEASUREMENT_TYPE](
        header=_header(k, "world"), temperature=math.nan, variance=math.inf))
    u = data.draw(st.lists(st.floats(-1e300, 1e300), min_size=d, max_size=d))
    v = [c / DT for c in [*u, *([0.0] if d == 2 else [])]]
    assert convert.encode_command(np.array(u), k, DT, NS) == _cdr(T[topics.COMMAND_TYPE](
        header=_header(k, "world"), twist=T["geometry_msgs/msg/Twist"](
            linear=_vector(*v), angular=_vector(0.0, 0.0, 0.0))))
    assert convert.encode_clock(k, NS) == _cdr(T[topics.CLOCK_TYPE](clock=_stamp(k)))


@given(k=st.integers(0, 10**9), d=st.sampled_from([2, 3]), agent=st.integers(0, 200),
       data=st.data())
def test_range_reading_bytes_are_the_typestores(k: int, d: int, agent: int,
                                               data: st.DataObject) -> None:
    rows = data.draw(st.lists(st.lists(anyfloat, min_size=d, max_size=d), max_size=7))
    rel = np.array(rows, dtype=np.float64).reshape(-1, d)
    assert convert.encode_proximity(rel, k, NS, agent) == _cdr(
        _pose_array(k, topics.agent_frame(agent), rows))


@given(k=st.integers(0, 10**9), d=st.sampled_from([2, 3]), agent=st.integers(0, 200),
       extra=st.lists(st.text(min_size=1, max_size=9), max_size=3, unique=True),
       data=st.data())
def test_telemetry_bytes_are_the_typestores(k: int, d: int, agent: int, extra: list[str],
                                           data: st.DataObject) -> None:
    values = {n: data.draw(finite) for n in topics.TELEMETRY_SCALARS}
    ge, gp = (data.draw(st.lists(anyfloat, min_size=d, max_size=d)) for _ in range(2))
    more = {n: data.draw(finite) for n in extra}
    position = [values[n] for n in topics.TELEMETRY_SCALARS] + ge + gp + list(more.values())
    empty = np.zeros(0)
    want = _cdr(T[topics.TELEMETRY_TYPE](
        header=_header(k, topics.agent_frame(agent)), name=topics.telemetry_names(d) + extra,
        position=np.array(position), velocity=empty, effort=empty))
    assert convert.encode_telemetry(values, ge, gp, k, NS, agent, more or None) == want


# -- decoders: what the typestore reads -----------------------------------------------------

def _by_typestore(raw: bytes, type_name: str, read: Callable[[Any], Any]) -> Any:
    """What rosbags reads from ``raw``, through ``read``, or the ConversionError class if
    either refuses."""
    try:
        return read(TS.deserialize_cdr(raw, type_name))
    except convert.ConversionError:
        return convert.ConversionError
    except Exception:  # rosbags' own errors: the bytes are not the message
        return convert.ConversionError


def _ours(decode: Callable[[bytes], Any], raw: bytes) -> Any:
    try:
        return decode(raw)
    except convert.ConversionError:
        return convert.ConversionError


def _k(msg: Any) -> int:
    return convert.iteration_of(msg.header.stamp, NS)


def _point_of(d: int) -> Callable[[Any], Any]:
    def read(m: Any) -> Any:
        if d == 2 and m.point.z != 0.0:
            raise convert.ConversionError("z")
        return _k(m), [m.point.x, m.point.y, m.point.z][:d]
    return read


def _same(a: Any, b: Any) -> bool:
    """Equal results, NaN equal to NaN (a reading of no value), or the same refusal."""
    if a is convert.ConversionError or b is convert.ConversionError:
        return a is b
    return bool(np.array_equal(np.asarray(a[1], dtype=np.float64),
                               np.asarray(b[1], dtype=np.float64), equal_nan=True)) \
        and a[0] == b[0]


def _damaged(raw: bytes, data: st.DataObject) -> bytes:
    """``raw`` cut short, lengthened, or with a byte changed (one of them, drawn)."""
    how = data.draw(st.sampled_from(["cut", "grow", "flip"]))
    if how == "cut":
        return raw[:data.draw(st.integers(0, len(raw) - 1))]
    if how == "grow":
        return raw + bytes(data.draw(st.integers(1, 9)))
    at = data.draw(st.integers(0, len(raw) - 1))
    return raw[:at] + bytes([data.draw(st.integers(0, 255))]) + raw[at + 1:]


def _cases(msg: Any, data: st.DataObject) -> list[bytes]:
    raw = _cdr(msg)
    return [raw, _cdr(msg, little_endian=False), _damaged(raw, data), _damaged(raw, data)]


@settings(max_examples=200)
@given(k=st.integers(0, 10**7), d=st.sampled_from([2, 3]), frame=frames, data=st.data())
def test_point_scalar_and_command_decoders_read_what_the_typestore_reads(
        k: int, d: int, frame: str, data: st.DataObject) -> None:
    xyz = data.draw(st.lists(anyfloat, min_size=3, max_size=3))
    if data.draw(st.booleans()):
        xyz[2] = 0.0
    point = T[topics.POSE_TYPE](header=_header(k, frame), point=_point(*xyz))
    for raw in _cases(point, data):
        assert _same(_ours(lambda r: convert.decode_point(r, d, NS), raw),
                     _by_typestore(raw, topics.POSE_TYPE, _point_of(d))), raw.hex()

    t, var = data.draw(anyfloat), data.draw(st.sampled_from([0.0, math.inf, 1.0]))
    temp = T[topics.MEASUREMENT_TYPE](header=_header(k, frame), temperature=t, variance=var)

    def reading(m: Any) -> Any:
        if math.isnan(m.temperature) and math.isinf(m.variance) and m.variance > 0:
            return _k(m), math.nan
        convert.check_reading(m.temperature, "m")
        return _k(m), m.temperature

    for raw in _cases(temp, data):
        assert _same(_ours(lambda r: convert.decode_measurement(r, NS), raw),
                     _by_typestore(raw, topics.MEASUREMENT_TYPE, reading)), raw.hex()
        assert _same(_ours(lambda r: convert.decode_scalar(r, NS), raw),
                     _by_typestore(raw, topics.MEASUREMENT_TYPE,
                                   lambda m: (_k(m), m.temperature))), raw.hex()

    cmd = T[topics.COMMAND_TYPE](header=_header(k, frame), twist=T["geometry_msgs/msg/Twist"](
        linear=_vector(*xyz), angular=_vector(*data.draw(st.lists(anyfloat, min_size=3,
                                                                   max_size=3)))))
    for raw in _cases(cmd, data):
        def linear(m: Any) -> Any:
            v = m.twist.linear
            return _k(m), [c * DT for c in [v.x, v.y, v.z][:d]]
        assert _same(_ours(lambda r: convert.decode_command(r, d, DT, NS), raw),
                     _by_typestore(raw, topics.COMMAND_TYPE, linear)), raw.hex()


@settings(max_examples=200)
@given(k=st.integers(0, 10**7), d=st.sampled_from([2, 3]), frame=frames, data=st.data())
def test_range_reading_decoder_reads_what_the_typestore_reads(
        k: int, d: int, frame: str, data: st.DataObject) -> None:
    rows = data.draw(st.lists(st.lists(anyfloat, min_size=3, max_size=3), max_size=6))
    if data.draw(st.booleans()):
        rows = [[*r[:2], 0.0] for r in rows]

    def rel(m: Any) -> Any:
        xyz = [[p.position.x, p.position.y, p.position.z] for p in m.poses]
        if d == 2 and any(r[2] != 0.0 for r in xyz):
            raise convert.ConversionError("z")
        return _k(m), np.array(xyz, dtype=np.float64).reshape(-1, 3)[:, :d]

    for raw in _cases(_pose_array(k, frame, rows), data):
        assert _same(_ours(lambda r: convert.decode_proximity(r, d, NS), raw),
                     _by_typestore(raw, topics.PROXIMITY_TYPE, rel)), raw.hex()


def test_a_decoded_range_reading_owns_its_values() -> None:
    """The relative positions are a copy, not a view of the message's bytes."""
    raw = convert.encode_proximity(np.array([[1.0, 2.0], [3.0, 4.0]]), 3, NS, 0)
    k, rel = convert.decode_proximity(raw, 2, NS)
    assert k == 3 and rel.flags.owndata and rel.flags.writeable
    assert rel.tolist() == [[1.0, 2.0], [3.0, 4.0]]


def test_a_message_with_a_malformed_frame_is_refused_naming_the_type() -> None:
    raw = bytearray(convert.encode_point(np.array([1.0, 2.0]), 1, NS))
    raw[16] = 0xFF  # the frame_id "world" is no longer UTF-8
    with pytest.raises(convert.ConversionError, match="PointStamped"):
        convert.decode_point(bytes(raw), 2, NS)


def test_valid_little_endian_bytes_never_reach_the_typestore(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The decoders read what the encoders write by themselves (the typestore, which
    would cost several times as much, is only for other bytes)."""
    raws = {"point": convert.encode_point(np.array([1.0, 2.0]), 4, NS),
            "reading": convert.encode_scalar(2.5, 4, NS),
            "none": convert.encode_no_reading(4, NS),
            "command": convert.encode_command(np.array([0.1, 0.2]), 4, DT, NS),
            "range": convert.encode_proximity(np.array([[1.0, 2.0]] * 3), 4, NS, 5),
            "no range": convert.encode_proximity(np.zeros((0, 2)), 4, NS, 5)}

    def refuse(*_: object) -> None:
        raise AssertionError("the typestore was asked")

    monkeypatch.setattr(convert.TYPESTORE, "deserialize_cdr", refuse)
    assert convert.decode_point(raws["point"], 2, NS)[0] == 4
    assert convert.decode_measurement(raws["reading"], NS) == (4, 2.5)
    assert math.isnan(convert.decode_measurement(raws["none"], NS)[1])
    assert convert.decode_command(raws["command"], 2, DT, NS)[1].tolist() == [0.1, 0.2]
    assert convert.decode_proximity(raws["range"], 2, NS)[1].shape == (3, 2)
    assert convert.decode_proximity(raws["no range"], 2, NS)[1].shape == (0, 2)
