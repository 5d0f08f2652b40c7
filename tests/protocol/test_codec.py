import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.codec import Limits, decode, encode
from protocol.inbound import RejectLog, accept
from protocol.messages import (
    ALL_MESSAGES,
    Beacon,
    Context,
    ControlMsg,
    RoundFrame,
    RxBundle,
    TickMsg,
    f64,
    i32,
)

CTX = Context(n_sensors=20, n_cells=625, dims=2)


def round_frame(sender: int = 3, k: int = 5, r: int = 7, tick: int = 11) -> RoundFrame:
    return RoundFrame(
        sender=sender,
        tick=tick,
        round=2,
        degree=4,
        paper_cells=i32(np.arange(k) * 3),
        paper_degree=f64(np.ones(k)),
        paper_state=f64(np.arange(4 * k).reshape(k, 4) / 7),
        ratio_cells=i32(np.arange(r)),
        ratio_state=f64(np.ones((r, 2))),
    )


def same(a: object, b: object) -> bool:
    assert type(a) is type(b)
    for name in type(a).model_fields:  # type: ignore[attr-defined]
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            if x.dtype != y.dtype or not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True


def test_kinds_are_unique() -> None:
    assert len({m.KIND for m in ALL_MESSAGES}) == len(ALL_MESSAGES)


@settings(max_examples=50, deadline=None)
@given(
    k=st.integers(0, 40),
    r=st.integers(0, 40),
    values=st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=1),
)
def test_round_trip_keeps_every_field_and_byte(k: int, r: int, values: list[float]) -> None:
    msg = round_frame(k=k, r=r)
    data = encode(msg)
    back = decode(data, RoundFrame)
    assert same(msg, back)
    assert encode(back) == data
    tick = TickMsg(
        sensor=1,
        tick=2,
        q=f64([values[0], 1]),
        p=f64([0, 0]),
        cells=i32([4]),
        values=f64(values),
        variances=f64([0.3]),
    )
    assert same(decode(encode(tick), TickMsg), tick)


def test_arrays_travel_as_raw_little_endian_bytes() -> None:
    data = encode(ControlMsg(sender=1, tick=0, u=f64([1.5, -2.0])))
    assert struct.pack("<2d", 1.5, -2.0) in data
    assert b"1.5" not in data  # not as JSON text


def reasons(data: bytes, expect: type = RoundFrame, sender: int | None = None) -> dict[str, int]:
    log = RejectLog("test")
    assert accept(data, expect, CTX, log, sender=sender) is None
    return dict(log.counts)


def test_each_kind_of_bad_frame_is_rejected_and_counted() -> None:
    good = encode(round_frame())
    assert accept(good, RoundFrame, CTX, RejectLog("t")) is not None
    assert reasons(good[:10]) == {"truncated": 1}
    assert reasons(good[:-3]) == {"truncated": 1}
    assert reasons(good + b"x") == {"malformed": 1}
    assert reasons(b"XX" + good[2:]) == {"bad-magic": 1}
    assert reasons(good[:2] + bytes([9]) + good[3:]) == {"wrong-version": 1}
    assert reasons(good[:4] + bytes([99]) + good[5:]) == {"wrong-version": 1}
    assert reasons(good[:3] + bytes([77]) + good[4:]) == {"unknown-kind": 1}
    assert reasons(good, expect=TickMsg) == {"unexpected-kind": 1}
    assert reasons(good, sender=4) == {"impersonation": 1}
    big = Limits(max_frame_bytes=100)
    log = RejectLog("t")
    assert accept(good, RoundFrame, CTX, log, limits=big) is None
    assert log.counts == {"oversized": 1}
    out_of_range = encode(round_frame(sender=25))
    assert reasons(out_of_range) == {"out-of-range": 1}


def test_nan_and_inconsistent_arrays_are_rejected() -> None:
    data = bytearray(encode(ControlMsg(sender=1, tick=0, u=f64([1.5, -2.0]))))
    data[-8:] = struct.pack("<d", float("nan"))
    assert reasons(bytes(data), expect=ControlMsg) == {"non-finite": 1}
    with pytest.raises(ValueError, match="increasing"):
        Beacon(
            sender=0, tick=0, q=f64([0, 0]), p=f64([0, 0]), cells=i32([3, 2]), variances=f64([1, 1])
        )
    with pytest.raises(ValueError, match="offsets"):
        RxBundle(
            receiver=0,
            tick=0,
            round=0,
            senders=i32([1]),
            offsets=np.array([0, 5], dtype="<i8"),
            frames=np.zeros(3, dtype=np.uint8),
        )


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_never_raise_out_of_accept(data: bytes) -> None:
    log = RejectLog("fuzz")
    assert accept(data, RoundFrame, CTX, log) is None
    assert log.total == 1


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2000), st.integers(0, 255))
def test_flipping_any_byte_of_a_frame_never_raises(pos: int, value: int) -> None:
    good = bytearray(encode(round_frame()))
    good[pos % len(good)] = value
    log = RejectLog("fuzz")
    msg = accept(bytes(good), RoundFrame, CTX, log)
    assert (msg is None) == (log.total == 1)
