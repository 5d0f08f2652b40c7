"""protocol/frame_batch.py: many frames read and checked at once, by the one-frame rules.

The one-frame reader (`protocol.frames.read`) states the rules; the batch reader must give
every frame the same verdict, whatever else shares the buffer, and the accepted frames' blocks
to the byte. Both are given valid frames of every block, and the same changed a byte, a word
or a length at a time, mixed; and the batch writer must write a table's frames as each frame's
own `encode` does.
"""

from __future__ import annotations

import numpy as np
import pytest

from coopsense.protocol.checks import Context, Rejected
from coopsense.protocol.frame_batch import read_frames, write_frames
from coopsense.protocol.frame_table import FrameTable
from coopsense.protocol.frames import Beacon, RoundFrame, read_frame
from tests.protocol.support import mutate, sample

KINDS = {3: Beacon, 4: RoundFrame}


def one_by_one(
    messages: list[bytes], ctx: Context, reasons: list[str] | None = None
) -> list[Beacon | RoundFrame | None]:
    """Each message as the one-frame reader takes it (None: refused, its reason noted)."""
    out: list[Beacon | RoundFrame | None] = []
    for m in messages:
        try:
            out.append(read_frame(m, ctx))
        except Rejected as err:
            out.append(None)
            if reasons is not None:
                reasons.append(err.reason)
    return out


def messages_of(seed: int, count: int, *, big: bool) -> tuple[list[bytes], Context]:
    """Valid beacons and round frames (`big`: of 17 to 40 rows a block, in a bigger swarm) and
    changed copies of them, mixed."""
    rng = np.random.default_rng(seed)
    out: list[bytes] = []
    ctx = sample("round-frame", seed, big=big).ctx
    for k in range(count):
        kind = ("round-frame", "beacon")[k % 2]
        good = sample(kind, 1000 * seed + k, big=big).encode()
        out.append(
            good if rng.random() < 0.3 else mutate(rng, good, start=int(rng.integers(0, 40)))
        )
    return out, ctx


def batch_of(messages: list[bytes]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    sizes = np.array([len(m) for m in messages], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    data = np.frombuffer(b"".join(messages), dtype=np.uint8)
    return data, starts, sizes


@pytest.mark.parametrize("big", [False, True], ids=["small", "big"])
@pytest.mark.parametrize("seed", range(8))
def test_every_frame_gets_the_one_frame_verdict_and_its_blocks_to_the_byte(
    seed: int, big: bool
) -> None:
    messages, ctx = messages_of(seed, 60, big=big)
    reasons: list[str] = []
    expected = one_by_one(messages, ctx, reasons)
    got = read_frames(*batch_of(messages), ctx)
    verdicts = [m is not None for m in expected]
    assert got.ok.tolist() == verdicts
    assert 0 < sum(verdicts) < len(messages)  # some of each: the test decided something
    # and refusals that got past the structure to the values
    assert {"invalid", "out-of-range", "non-finite"} & set(reasons), reasons
    for kind, (where, table) in got.tables.items():
        assert len(where) == len(table)
        for row, k in enumerate(where.tolist()):
            want = expected[k]
            assert isinstance(want, KINDS[kind])
            assert (table.sender[row], table.tick[row], table.round[row]) == (
                want.ident, want.tick, want.round
            )  # fmt: skip
            assert (table.incarnation[row], table.degree[row]) == (want.incarnation, want.degree)
            for name, values in want.blocks.items():
                assert np.array_equal(table.column(name).of(row), values), name
            extra = {n for n, c in table.columns.items() if len(c.of(row)) and n not in want.blocks}
            assert not extra


def test_a_frame_changed_in_its_padding_or_its_directory_is_refused_as_alone() -> None:
    ctx = sample("round-frame", 0).ctx
    good = sample("round-frame", 3).encode()
    cases = [good, good[:-1], good + b"\0" * 8, good[:24] + b"\xff" + good[25:]]
    pad = bytearray(good)
    pad[-1] = 1  # the last float block's last byte: still a valid double, no padding there
    cases.append(bytes(pad))
    got = read_frames(*batch_of(cases), ctx)
    assert got.ok.tolist() == [m is not None for m in one_by_one(cases, ctx)]


@pytest.mark.parametrize("seed", range(6))
def test_a_tables_frames_are_written_as_each_one_encodes_itself(seed: int) -> None:
    for kind in ("round-frame", "beacon"):
        msgs = [sample(kind, 100 * seed + k).message() for k in range(7)]
        table = FrameTable.of_frames(msgs, msgs[0].LAYOUT)
        data, sizes = write_frames(table)
        assert sizes.tolist() == [len(m.encode()) for m in msgs]
        assert data == b"".join(m.encode() for m in msgs)


def value_changes(blocks: dict[str, np.ndarray]) -> list[dict[str, np.ndarray]]:
    """The frame's blocks changed one value or one length at a time, every block in turn, in
    the ways the rules forbid: out of range, repeated or out of order, below a floor, not a
    number, not positive, a size that does not add up (or wraps around), rows that do not
    match."""
    out = []

    def changed(name: str, values: np.ndarray) -> None:
        out.append({**blocks, name: values})

    for name, a in blocks.items():
        if not len(a):
            continue
        if a.dtype.kind == "f":
            for bad in (np.nan, np.inf, 0.0, -1.0):
                b = a.copy()
                b.reshape(-1)[0] = bad
                changed(name, b)
        elif a.dtype.kind in "iu" and name != "user.names":
            flat = a.reshape(-1)
            top = np.iinfo(a.dtype).max
            for bad in (
                -2,
                -1,
                min(int(flat.max()) + 1, top),
                2**62 if a.dtype.itemsize == 8 else 2**30,
            ):
                b = a.copy()
                b.reshape(-1)[-1] = bad
                changed(name, b)
            if len(a) > 1:
                b = a.copy()
                b[-1] = b[-2]  # repeated
                changed(name, b)
                changed(name, a[::-1].copy())  # out of order
        changed(name, a[:-1].copy())  # a row short
    return out


@pytest.mark.parametrize("kind", ["round-frame", "beacon"])
@pytest.mark.parametrize("seed", range(4))
def test_every_rule_gives_the_same_verdict_in_the_batch_as_alone(kind: str, seed: int) -> None:
    s = sample(kind, 50 + seed)
    cases = [s.encode(blocks) for blocks in value_changes(s.blocks)]
    cases += [
        s.cls(s.ident, s.tick, s.blocks, round_=r, degree=d, incarnation=1).encode()
        for r, d in ((0, 0), (1, 0), (1000, 3), (1001, 0), (0, 7))
    ]
    cases.append(s.cls(s.ctx.n_sensors, s.tick, s.blocks, round_=s.round).encode())
    reasons: list[str] = []
    expected = one_by_one(cases, s.ctx, reasons)
    got = read_frames(*batch_of(cases), s.ctx)
    assert got.ok.tolist() == [m is not None for m in expected]
    assert {"invalid", "out-of-range", "non-finite"} <= set(reasons), set(reasons)
