"""The hot path's messages: a frame with every block filled round trips, and each field broken
on its own is refused for the reason it breaks (structure-aware fuzzing)."""

import contextlib
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsense.protocol.checks import Context, Rejected
from coopsense.protocol.frames import (
    Batch,
    Beacon,
    ControlMsg,
    Delivery,
    RoundFrame,
    TickMsg,
    WireMessage,
    batch,
    deliveries,
    delivery,
    read,
)

CTX = Context(n_sensors=20, n_cells=625, dims=2)
I4, I8, F8 = "<i4", "<i8", "<f8"


def full_blocks() -> dict[str, np.ndarray]:
    """Every block of a round frame, filled and consistent."""
    a = np.array
    return {
        "stream.cells": a([3, 7, 9], I4),
        "stream.sigma": np.arange(6, dtype=F8).reshape(3, 2) + 1,
        "stream.to": a([2, 5], I4),
        "stream.to_link": a([[10, 9], [12, -1]], I8),
        "stream.from": a([1, 2], I4),
        "stream.from_link": a([[5, 10, 9], [6, -1, -1]], I8),
        "stream.base_to": a([5], I4),
        "stream.base_sizes": a([2], I4),
        "stream.base_cells": a([3, 9], I4),
        "stream.base": np.ones((2, 2)),
        "stream.closed_to": a([1, 1], I4),
        "stream.closed_link": a([[3, 2], [4, 1]], I8),
        "stream.closed_cells": a([2, 8, 5], I4),  # blocks [2, 8] and [5]
        "stream.closed_rho": np.ones((3, 2)),
        "stream.reclaimed_to": a([4], I4),
        "stream.reclaimed_epoch": a([7], I8),
        "paper.cells": a([1, 2], I4),
        "paper.degree": a([1.0, 2.0]),
        "paper.state": np.ones((2, 4)),
        "ratio.cells": a([0, 4], I4),
        "ratio.state": np.ones((2, 2)),
    }


def frame(sender: int = 3, round_: int = 2, **changed: Any) -> bytes:
    blocks = full_blocks() | {k.replace("__", "."): v for k, v in changed.items()}
    return RoundFrame(sender, 11, blocks, round_=round_, degree=4).encode()


def verdict(data: bytes, kinds: tuple[type[WireMessage], ...] = (RoundFrame,)) -> str:
    with pytest.raises(Rejected) as caught:
        read(data, kinds, CTX)
    return caught.value.reason


def test_a_frame_with_every_block_round_trips() -> None:
    data = frame()
    got = read(data, (RoundFrame,), CTX)
    assert (got.sender, got.tick, got.round, got.degree) == (3, 11, 2, 4)
    for name, value in full_blocks().items():
        assert np.array_equal(got.get(name), value), name
        assert got.get(name).dtype == RoundFrame.LAYOUT.by_name[name].np_dtype
    assert got.encode() == data


NAN = np.array([[1.0, np.nan]])


@pytest.mark.parametrize(
    ("changed", "reason"),
    [
        ({"sender": 20}, "out-of-range"),
        ({"round_": 0}, "invalid"),
        ({"stream__cells": np.array([3, 3, 9], I4)}, "invalid"),
        ({"stream__cells": np.array([3, 7, 625], I4)}, "out-of-range"),
        ({"stream__cells": np.array([-1, 7, 9], I4)}, "out-of-range"),
        ({"stream__sigma": np.ones((2, 2))}, "invalid"),
        ({"stream__sigma": np.vstack([NAN, np.ones((2, 2))])}, "non-finite"),
        ({"stream__to": np.array([5, 2], I4)}, "invalid"),
        ({"stream__to": np.array([2, 20], I4)}, "out-of-range"),
        ({"stream__to_link": np.array([[-1, 9], [12, -1]], I8)}, "invalid"),
        ({"stream__from_link": np.array([[5, 10, -2], [6, -1, -1]], I8)}, "invalid"),
        ({"stream__base_to": np.array([7], I4)}, "invalid"),
        ({"stream__base_sizes": np.array([3], I4)}, "invalid"),
        ({"stream__base_cells": np.array([9, 3], I4)}, "invalid"),
        ({"stream__base": np.vstack([NAN, np.ones((1, 2))])}, "non-finite"),
        ({"stream__closed_link": np.array([[3, 2], [4, 2]], I8)}, "invalid"),
        ({"stream__closed_cells": np.array([8, 2, 5], I4)}, "invalid"),
        ({"stream__closed_to": np.array([20, 1], I4)}, "out-of-range"),
        ({"stream__reclaimed_epoch": np.array([-1], I8)}, "invalid"),
        ({"paper__state": np.ones((3, 4))}, "invalid"),
        ({"paper__degree": np.array([1.0, np.inf])}, "non-finite"),
        ({"ratio__cells": np.array([4, 0], I4)}, "invalid"),
    ],
)
def test_each_field_broken_alone_is_refused_for_its_reason(
    changed: dict[str, Any], reason: str
) -> None:
    assert verdict(frame(**changed)) == reason


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 10_000), st.integers(0, 255))
def test_no_flipped_byte_of_a_full_frame_raises_anything_but_a_verdict(
    pos: int, value: int
) -> None:
    data = bytearray(frame())
    data[pos % len(data)] = value
    with contextlib.suppress(Rejected):
        read(bytes(data), (RoundFrame,), CTX)


def tick(**changed: Any) -> bytes:
    blocks = {
        "q": np.zeros(2),
        "p": np.zeros(2),
        "cells": np.array([4, 6], I4),
        "values": np.array([1.0, 2.0]),
        "variances": np.array([0.3, 0.2]),
    } | changed
    return TickMsg(1, 2, blocks).encode()


def test_ticks_controls_and_beacons_are_checked_against_the_swarm() -> None:
    assert read(tick(), (TickMsg,), CTX).values.tolist() == [1.0, 2.0]
    assert verdict(tick(variances=np.array([0.3, 0.0])), (TickMsg,)) == "invalid"
    assert verdict(tick(values=np.array([1.0])), (TickMsg,)) == "invalid"
    assert verdict(tick(q=np.zeros(3)), (TickMsg,)) == "out-of-range"
    assert verdict(tick(cells=np.array([6, 4], I4)), (TickMsg,)) == "invalid"
    control = ControlMsg(20, 0, {"u": np.zeros(2)}).encode()
    assert verdict(control, (ControlMsg,)) == "out-of-range"
    beacon = Beacon(1, 0, {"q": np.zeros(2), "p": np.zeros(2)}, round_=1).encode()
    assert verdict(beacon, (Beacon,)) == "invalid"  # a beacon is round 0
    assert verdict(frame(), (Beacon,)) == "unexpected-kind"


def test_a_batch_carries_its_messages_and_their_senders_unchanged() -> None:
    frames = [(4, frame(sender=4)), (2, frame(sender=2)), (2, frame(sender=2, round_=3))]
    got = read(batch(frames), (Batch,), CTX)
    assert [(i, bytes(raw)) for i, raw in got.messages()] == sorted(frames, key=lambda f: f[0])


def test_a_broken_batch_is_refused() -> None:
    data = batch([(2, frame(sender=2)), (4, frame(sender=4))])
    good = read(data, (Batch,), CTX)
    for blocks, reason in [
        ({"ids": np.array([4, 2], I4)}, "invalid"),
        ({"ids": np.array([2, 20], I4)}, "out-of-range"),
        ({"sizes": good.get("sizes") - 1}, "invalid"),
    ]:
        broken = Batch(0, 0, good.blocks | blocks).encode()
        assert verdict(broken, (Batch,)) == reason, blocks
    # a size that moves the cut between the two keeps the sum: caught by the frames' checks
    shifted = Batch(0, 0, good.blocks | {"sizes": good.get("sizes") + np.array([8, -8], I4)})
    for sender, raw in read(shifted.encode(), (Batch,), CTX).messages():
        with pytest.raises(Rejected):
            read(raw, (RoundFrame,), CTX)
        assert sender in (2, 4)


def test_a_delivery_gives_each_receiver_its_frames_and_nothing_else() -> None:
    frames = {s: frame(sender=s) for s in (1, 3, 5)}
    data = delivery(11, 2, frames, {7: [1, 5], 8: [], 9: [3]})
    got = read(data, (Delivery,), CTX)
    assert (got.tick, got.round) == (11, 2)
    bundles = {r: [(s, bytes(raw)) for s, raw in heard] for r, heard in got.bundles()}
    assert bundles == {7: [(1, frames[1]), (5, frames[5])], 8: [], 9: [(3, frames[3])]}


@pytest.mark.parametrize(("room", "messages"), [(3, 6), (5, 6), (6, 1)])
def test_a_slot_too_heavy_for_one_delivery_goes_in_several_each_within_the_budget(
    room: int, messages: int
) -> None:
    # six receivers, each hearing five of six senders: two receivers together need six frames
    frames = {s: frame(sender=s) for s in range(6)}
    heard = {r: [(s, frames[s]) for s in range(6) if s != r - 10] for r in range(10, 16)}
    budget = room * len(frames[0])
    sent = deliveries(4, 1, heard, budget)
    got: dict[int, list[tuple[int, bytes]]] = {}
    for data in sent:
        msg = read(data, (Delivery,), CTX)
        assert (msg.tick, msg.round) == (4, 1)
        bundles = msg.bundles()
        if len(bundles) > 1:
            assert len(msg.blocks["frames"]) <= budget
        for receiver, taken in bundles:
            assert receiver not in got
            got[receiver] = [(s, bytes(raw)) for s, raw in taken]
    assert got == heard
    assert len(sent) == messages
    assert len(deliveries(4, 1, heard)) == 1  # the default budget holds them all
    assert deliveries(4, 1, {}) == []


def test_a_broken_delivery_is_refused() -> None:
    good = read(delivery(1, 1, {1: frame(sender=1)}, {7: [1], 8: [1]}), (Delivery,), CTX)
    for blocks, reason in [
        ({"picks": np.array([0, 1], I4)}, "out-of-range"),
        ({"counts": np.array([2, 1], I4)}, "invalid"),
        ({"receivers": np.array([8, 7], I4)}, "invalid"),
        ({"receivers": np.array([7, 20], I4)}, "out-of-range"),
        ({"counts": np.array([2, 0], I4), "picks": np.array([0, 0], I4)}, "invalid"),
    ]:
        broken = Delivery(0, 1, good.blocks | blocks, round_=1).encode()
        assert verdict(broken, (Delivery,)) == reason, blocks
