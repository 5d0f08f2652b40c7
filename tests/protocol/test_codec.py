"""The control plane's codec: every control message round trips; bad bytes are refused."""

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsense.protocol.checks import Context
from coopsense.protocol.codec import decode, encode
from coopsense.protocol.inbound import RejectLog, accept
from coopsense.protocol.messages import (
    ALL_MESSAGES,
    Fault,
    HostStats,
    ReadingsMsg,
    WorldState,
    f64,
    i32,
)
from coopsense.protocol.wire import Limits

CTX = Context(n_sensors=20, n_cells=625, dims=2)


def state(k: int = 3, tick: int = 11) -> WorldState:
    return WorldState(tick=tick, ids=i32(np.arange(k)), q=f64(np.arange(2 * k).reshape(k, 2) / 7))


def test_kinds_are_unique() -> None:
    assert len({m.KIND for m in ALL_MESSAGES}) == len(ALL_MESSAGES)


@settings(max_examples=50, deadline=None)
@given(k=st.integers(0, 20), values=st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=5))
def test_round_trip_keeps_every_field_and_byte(k: int, values: list[float]) -> None:
    msg = state(k)
    data = encode(msg)
    back = decode(data, WorldState)
    assert back.tick == msg.tick
    assert np.array_equal(back.q, msg.q)
    assert np.array_equal(back.ids, msg.ids)
    assert back.ids.dtype == msg.ids.dtype
    assert encode(back) == data
    n = len(values)
    readings = ReadingsMsg(
        tick=2,
        sensors=i32(np.zeros(n)),
        cells=i32(np.arange(n)),
        values=f64(values),
        variances=f64(np.full(n, 0.3)),
    )
    again = decode(encode(readings), ReadingsMsg)
    assert np.array_equal(again.values, readings.values)
    stats = HostStats(host="0-9", rejected={"invalid": 2}, published_bytes=5)
    assert decode(encode(stats), HostStats) == stats


def test_arrays_travel_as_raw_little_endian_bytes() -> None:
    data = encode(WorldState(tick=0, ids=i32([0]), q=f64([[1.5, -2.0]])))
    assert struct.pack("<2d", 1.5, -2.0) in data
    assert b"1.5" not in data  # not as JSON text


def reasons(data: bytes, expect: type = WorldState) -> dict[str, int]:
    log = RejectLog("test")
    assert accept(data, expect, CTX, log) is None
    return dict(log.counts)


def test_each_kind_of_bad_message_is_rejected_and_counted() -> None:
    good = encode(state())
    assert accept(good, WorldState, CTX, RejectLog("t")) is not None
    assert reasons(good[:10]) == {"truncated": 1}
    assert reasons(good[:-3]) == {"truncated": 1}
    assert reasons(good + b"x") == {"malformed": 1}
    assert reasons(b"XX" + good[2:]) == {"bad-magic": 1}
    assert reasons(good[:2] + bytes([9]) + good[3:]) == {"wrong-version": 1}
    assert reasons(good[:4] + bytes([99]) + good[5:]) == {"wrong-version": 1}
    assert reasons(good[:3] + bytes([77]) + good[4:]) == {"unknown-kind": 1}
    assert reasons(good, expect=Fault) == {"unexpected-kind": 1}
    log = RejectLog("t")
    assert accept(good, WorldState, CTX, log, limits=Limits(max_bytes=100)) is None
    assert log.counts == {"oversized": 1}
    assert reasons(encode(WorldState(tick=0, ids=i32([25]), q=f64([[0.0, 0]])))) == {
        "out-of-range": 1
    }


def test_a_nan_is_refused() -> None:
    data = bytearray(encode(WorldState(tick=0, ids=i32([1]), q=f64([[1.5, -2.0]]))))
    data[-8:] = struct.pack("<d", float("nan"))
    assert reasons(bytes(data)) == {"non-finite": 1}
    with pytest.raises(ValueError, match="NaN"):
        WorldState(tick=0, ids=i32([1]), q=f64([[np.nan, 0.0]]))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_never_raise_out_of_accept(data: bytes) -> None:
    log = RejectLog("fuzz")
    assert accept(data, WorldState, CTX, log) is None
    assert log.total == 1


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2000), st.integers(0, 255))
def test_flipping_any_byte_of_a_message_never_raises(pos: int, value: int) -> None:
    good = bytearray(encode(state()))
    good[pos % len(good)] = value
    log = RejectLog("fuzz")
    msg = accept(bytes(good), WorldState, CTX, log)
    assert (msg is None) == (log.total == 1)
