"""The edge: nothing raises out of `accept`, and a frame heard by many sensors of one process
is checked once without any other frame slipping through on its coat-tails."""

import numpy as np

from coopsense.protocol.checks import Context
from coopsense.protocol.frames import Beacon, RoundFrame
from coopsense.protocol.inbound import RejectLog, SharedFrames
from tests.protocol.support import DOCUMENTED, Counts, mutate, sample

CTX = Context(n_sensors=20, n_cells=625, dims=2)


def frame(sender: int = 3, value: float = 1.0) -> bytes:
    blocks = {"stream.cells": np.array([2, 5], "<i4"), "stream.sigma": np.full((2, 2), value)}
    return RoundFrame(sender, 11, blocks, round_=2).encode()


def test_equal_bytes_are_checked_once_and_give_the_same_message() -> None:
    shared, log = SharedFrames(CTX), RejectLog("t")
    first = shared.take(memoryview(frame()), 3, log, "k")
    again = shared.take(memoryview(bytearray(frame())), 3, log, "k")  # equal bytes, a copy
    assert first is not None
    assert again is first
    assert shared.hits == 1
    assert log.total == 0


def test_other_bytes_under_the_same_header_are_checked_in_full() -> None:
    shared, log = SharedFrames(CTX), RejectLog("t")
    assert shared.take(memoryview(frame()), 3, log, "k") is not None
    forged = frame(value=float("nan"))  # the same header and length, a NaN inside
    assert len(forged) == len(frame())
    assert shared.take(memoryview(forged), 3, log, "k") is None
    assert dict(log.counts) == {"non-finite": 1}


def test_a_remembered_frame_named_for_another_sender_is_impersonation() -> None:
    shared, log = SharedFrames(CTX), RejectLog("t")
    shared.take(memoryview(frame(sender=3)), 3, log, "k")
    assert shared.take(memoryview(frame(sender=3)), 4, log, "k") is None
    assert dict(log.counts) == {"impersonation": 1}


def test_the_memo_is_bounded() -> None:
    shared, log = SharedFrames(CTX, size=8), RejectLog("t")
    for s in range(20):
        shared.take(memoryview(frame(sender=s)), s, log, "k")
    assert len(shared) <= 8


def test_changed_bytes_under_a_remembered_header_are_checked_in_full_and_never_crash() -> None:
    # changes past the header keep the memo's key (kind, sender, incarnation, tick, round and,
    # most often, the length): each must be checked in full, never handed the frame remembered
    rng = np.random.default_rng(5)
    s = sample("round-frame", 9)
    good = s.encode()
    shared, log = SharedFrames(s.ctx), Counts("fuzz")
    first = shared.take(memoryview(good), s.ident, log, "k")
    assert first is not None
    handed: dict[int, tuple[bytes, Beacon | RoundFrame]] = {id(first): (good, first)}
    taken = 0
    for _ in range(300):
        data = mutate(rng, good, start=24)
        got = shared.take(memoryview(data), s.ident, log, "k")
        if got is not None:
            taken += 1
            seen, _ = handed.setdefault(id(got), (data, got))
            assert seen == data  # a message handed out again only for the very same bytes
    assert set(log.counts) <= DOCUMENTED, dict(log.counts)  # no decoder-error
    assert 0 < taken < 300
    assert log.total == 300 - taken
