"""The hot path's messages (docs/WIRE.md, format 2).

Generated messages of every kind, every block filled, round trip bit for bit and are laid out
byte by byte as WIRE.md says; each field of a valid message corrupted on its own is refused,
through the hot path's own entry point (`inbound.accept`), and counted under the reason that
names it (structure-aware fuzzing); random changes to valid messages never make a reader raise
anything but a verdict.
"""

from __future__ import annotations

import struct
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pytest

from coopsense.protocol.checks import Context, Rejected
from coopsense.protocol.frames import (
    LAYOUTS,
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
from coopsense.protocol.inbound import RejectLog, SharedFrames, accept
from coopsense.protocol.wire import DEFAULT_LIMITS, Limits
from tests.protocol.support import (
    DOCUMENTED,
    MAKERS,
    SMALL,
    AnyArray,
    Counts,
    Sample,
    Verdicts,
    mutate,
    sample,
)

I4, I8 = "<i4", "<i8"

# docs/WIRE.md's tables, typed in from the document: kind number, then (id, name, dtype, width)
DOC: dict[type[WireMessage], tuple[int, list[tuple[int, str, str, int]]]] = {
    TickMsg: (
        1,
        [
            (1, "cells", "i4", 1),
            (20, "q", "f8", 1),
            (21, "p", "f8", 1),
            (22, "values", "f8", 1),
            (23, "variances", "f8", 1),
        ],
    ),
    ControlMsg: (2, [(20, "u", "f8", 1)]),
    Beacon: (
        3,
        [
            (1, "paper.cells", "i4", 1),
            (14, "user.sections", "i4", 3),
            (15, "user.cells", "i4", 1),
            (16, "user.arrays", "i4", 4),
            (17, "user.names", "u1", 1),
            (18, "user.ints", "i8", 1),
            (20, "q", "f8", 1),
            (21, "p", "f8", 1),
            (22, "paper.variances", "f8", 1),
            (70, "user.values", "f8", 1),
        ],
    ),
    RoundFrame: (
        4,
        [
            (1, "stream.cells", "i4", 1),
            (2, "stream.to", "i4", 1),
            (3, "stream.to_link", "i8", 2),
            (4, "stream.from", "i4", 1),
            (5, "stream.from_link", "i8", 3),
            (6, "stream.base_to", "i4", 1),
            (7, "stream.base_sizes", "i4", 1),
            (8, "stream.base_cells", "i4", 1),
            (9, "stream.closed_to", "i4", 1),
            (10, "stream.closed_link", "i8", 2),
            (11, "stream.closed_cells", "i4", 1),
            (12, "stream.reclaimed_to", "i4", 1),
            (13, "stream.reclaimed_epoch", "i8", 1),
            (14, "user.sections", "i4", 3),
            (15, "user.cells", "i4", 1),
            (16, "user.arrays", "i4", 4),
            (17, "user.names", "u1", 1),
            (18, "user.ints", "i8", 1),
            (19, "stream.upto", "i8", 1),
            (20, "paper.cells", "i4", 1),
            (21, "ratio.cells", "i4", 1),
            (40, "stream.sigma", "f8", 2),
            (41, "stream.base", "f8", 2),
            (42, "stream.closed_rho", "f8", 2),
            (50, "paper.degree", "f8", 1),
            (51, "paper.state", "f8", 4),
            (60, "ratio.state", "f8", 2),
            (70, "user.values", "f8", 1),
        ],
    ),
    Batch: (6, [(1, "ids", "i4", 1), (2, "sizes", "i4", 1), (3, "data", "u1", 1)]),
    Delivery: (
        7,
        [
            (1, "senders", "i4", 1),
            (2, "sizes", "i4", 1),
            (3, "frames", "u1", 1),
            (4, "receivers", "i4", 1),
            (5, "counts", "i4", 1),
            (6, "picks", "i4", 1),
        ],
    ),
}
ITEM = {"i4": 4, "i8": 8, "f8": 8, "u1": 1}
# each kind's schema version, as WIRE.md's header table says: 3 for a beacon and a round frame
# (user.*, with its free arrays)
VERSION = {TickMsg: 1, ControlMsg: 1, Beacon: 3, RoundFrame: 4, Batch: 1, Delivery: 1}
HEAD = "<2sBBBBHIIIHH"  # magic, format, kind, schema, flags, k, id, inc, tick, round, degree
FIELDS = ("magic", "format", "kind", "schema", "flags", "k", "id", "inc", "tick", "round", "degree")


def by_hand(s: Sample) -> bytes:
    """The bytes WIRE.md describes for a sample, built from the document's tables alone."""
    kind, doc = DOC[s.cls]
    present = [(i, name, dt, w) for i, name, dt, w in doc if len(s.blocks.get(name, ()))]
    head = struct.pack(
        HEAD,
        b"CS",
        2,
        kind,
        VERSION[s.cls],
        0,
        len(present),
        s.ident,
        s.incarnation,
        s.tick,
        s.round,
        s.degree,
    )
    entries = b"".join(struct.pack("<HHI", i, 0, len(s.blocks[name])) for i, name, _, _ in present)
    data = b""
    for _, name, dt, w in present:
        raw = np.ascontiguousarray(s.blocks[name], dtype="<" + dt if dt != "u1" else dt).tobytes()
        assert len(raw) == len(s.blocks[name]) * w * ITEM[dt]
        data += raw + bytes(-len(raw) % 8)
    return head + entries + data


def spans(data: bytes) -> list[tuple[int, int, int, int]]:
    """(entry offset, block id, data offset, data bytes) of each directory entry, walked by
    WIRE.md's rules (for corruptions that need to know where a block's bytes are)."""
    kind, k = data[3], struct.unpack_from("<H", data, 6)[0]
    sizes = {i: ITEM[dt] * w for i, _, dt, w in next(d for n, d in DOC.values() if n == kind)}
    out, at = [], 24 + 8 * k
    for e in range(k):
        block, _, rows = struct.unpack_from("<HHI", data, 24 + 8 * e)
        out.append((24 + 8 * e, block, at, rows * sizes[block]))
        at += rows * sizes[block] + (-rows * sizes[block] % 8)
    return out


def same_message(s: Sample, got: WireMessage) -> None:
    """got carries every field of s: header fields equal, every block of the layout present
    with its dtype and shape and the very bytes (so floats bit for bit, -0.0 and all)."""
    assert type(got) is s.cls
    assert (got.ident, got.incarnation, got.tick, got.round, got.degree) == (
        s.ident,
        s.incarnation,
        s.tick,
        s.round,
        s.degree,
    )
    assert got.blocks.keys() == s.cls.LAYOUT.by_name.keys()  # every block filled
    for b in s.cls.LAYOUT.order:
        want, have = s.blocks[b.name], got.blocks[b.name]
        assert len(want) >= 1, b.name
        assert have.dtype == b.np_dtype, b.name
        assert have.shape == want.shape, b.name
        assert have.tobytes() == np.ascontiguousarray(want, dtype=b.np_dtype).tobytes(), b.name


def test_each_kind_lays_out_its_blocks_as_docs_wire_md_says() -> None:
    for cls, (kind, doc) in DOC.items():
        layout = cls.LAYOUT
        assert (layout.kind, layout.version) == (kind, VERSION[cls])
        got = [(b.id, b.name, b.np_dtype.str[1:], b.width) for b in layout.order]
        assert got == doc, cls.__name__
    assert LAYOUTS.keys() == {kind for kind, _ in DOC.values()}


@pytest.mark.parametrize("big", [False, True], ids=["short-blocks", "long-blocks"])
@pytest.mark.parametrize("kind", MAKERS)
def test_generated_messages_with_every_block_filled_round_trip_bit_for_bit(
    kind: str, big: bool
) -> None:
    for seed in range(4 if kind in ("batch", "delivery") else 12):
        s = sample(kind, seed, big=big)
        data = s.encode()
        assert data == by_hand(s), seed
        got = read(data, s.expect, s.ctx)  # parsed and checked, as the hot path takes it
        same_message(s, got)
        assert got.encode() == data
        if isinstance(got, Batch):
            assert [bytes(raw) for _, raw in got.messages()] == s.inner
            assert [i for i, _ in got.messages()] == s.blocks["ids"].tolist()
            for sensor, raw in got.messages():
                assert read(raw, (TickMsg,), s.ctx).ident == sensor
        if isinstance(got, Delivery):
            picks, at = s.blocks["picks"].tolist(), 0
            for (receiver, heard), count in zip(got.bundles(), s.blocks["counts"], strict=True):
                assert [bytes(f) for _, f in heard] == [s.inner[p] for p in picks[at : at + count]]
                assert receiver in s.blocks["receivers"]
                at += int(count)
                for sender, raw in heard:
                    assert read(raw, (RoundFrame,), s.ctx).ident == sender


# NaN patterns a parse must keep bit for bit: quiet, with a payload, signalling, negative
NANS = np.array(
    [0x7FF8000000000000, 0x7FF80000DEADBEEF, 0x7FF0000000000001, 0xFFF8000000000000], "<u8"
)


@pytest.mark.parametrize("kind", ["round-frame", "tick", "beacon", "control"])
def test_parse_keeps_any_float_bits_and_the_check_refuses_a_nan_or_infinity_in_any_float_block(
    kind: str,
) -> None:
    s = sample(kind, 7)
    floats = [b for b in s.cls.LAYOUT.order if b.np_dtype == np.float64]
    assert floats
    for k, b in enumerate(floats):
        for bits in [*NANS.tolist(), 0x7FF0000000000000, 0xFFF0000000000000]:  # and +-inf
            values = np.array(s.blocks[b.name], dtype="<f8")
            values.reshape(-1).view("<u8")[k % values.size] = bits
            data = s.encode(s.blocks | {b.name: values})
            parsed = s.cls.from_bytes(data)  # structure only: any bits go through
            assert parsed.blocks[b.name].tobytes() == values.tobytes()
            with pytest.raises(Rejected) as caught:
                read(data, s.expect, s.ctx)
            assert caught.value.reason == "non-finite", b.name


# -- one field corrupted at a time ------------------------------------------------------------

Corrupt = Callable[[Sample, bytes], bytes]


@dataclass(frozen=True)
class Case:
    """One field of a valid sample corrupted: which sample, how, and the verdict expected."""

    name: str  # the test id: the field, then how it is broken
    sample: str
    corrupt: Corrupt
    reason: str
    says: str = ""  # what the verdict's detail names
    limits: Limits = DEFAULT_LIMITS
    prepare: Callable[[Sample], Sample] | None = None  # a valid variant of the sample first


def samples() -> dict[str, Sample]:
    """The valid messages the cases corrupt (>= 3 rows in every block, so that each can be
    repeated, swapped and cut); "round-frame-long" takes the checks' numpy paths."""
    out = {kind: sample(kind, 101, least=3) for kind in MAKERS}
    out["round-frame-long"] = sample("round-frame", 202, big=True)
    return out


SAMPLES = samples()
# the most rows of any block of the round frame's sample: a limit that it just meets
MOST_ROWS = max(len(b) for b in SAMPLES["round-frame"].blocks.values())


def header(name: str, value: int | bytes | Callable[[Sample, int], int]) -> Corrupt:
    def corrupt(s: Sample, data: bytes) -> bytes:
        fields = list(struct.unpack_from(HEAD, data))
        at = FIELDS.index(name)
        fields[at] = value(s, fields[at]) if callable(value) else value
        return struct.pack(HEAD, *fields) + data[24:]

    return corrupt


def entry(at: int, name: str, value: int | Callable[[int], int]) -> Corrupt:
    """Directory entry `at` (negative: from the end): its block id, reserved zero or rows."""

    def corrupt(s: Sample, data: bytes) -> bytes:
        offset = spans(data)[at][0]
        fields = list(struct.unpack_from("<HHI", data, offset))
        i = ("id", "zero", "rows").index(name)
        fields[i] = value(fields[i]) if callable(value) else value
        return data[:offset] + struct.pack("<HHI", *fields) + data[offset + 8 :]

    return corrupt


def entry_of(block: str, name: str, value: Callable[[int], int]) -> Corrupt:
    def corrupt(s: Sample, data: bytes) -> bytes:
        ids = [e[1] for e in spans(data)]
        return entry(ids.index(s.cls.LAYOUT.by_name[block].id), name, value)(s, data)

    return corrupt


def swap_entries(s: Sample, data: bytes) -> bytes:
    return data[:24] + data[32:40] + data[24:32] + data[40:]


def padded(data: bytes) -> tuple[int, int]:
    """(start, end) of the first block's padding that is not empty."""
    found = [(at + n, at + n + -n % 8) for _, _, at, n in spans(data) if n % 8]
    assert found, "the sample has no padded block"
    return found[0]


def pad_nonzero(s: Sample, data: bytes) -> bytes:
    lo, hi = padded(data)
    return data[:lo] + b"\x01" * (hi - lo) + data[hi:]


def pad_removed(s: Sample, data: bytes) -> bytes:
    lo, hi = padded(data)
    return data[:lo] + data[hi:]


def pad_doubled(s: Sample, data: bytes) -> bytes:
    _, hi = padded(data)
    return data[:hi] + bytes(8) + data[hi:]


def cut(n: int) -> Corrupt:
    return lambda s, data: data[:n]


def grow(extra: bytes) -> Corrupt:
    return lambda s, data: data + extra


def block(name: str, change: Callable[[AnyArray, Sample], AnyArray]) -> Corrupt:
    """The sample encoded again with one block changed (a copy; everything else as it was)."""

    def corrupt(s: Sample, data: bytes) -> bytes:
        return s.encode(s.blocks | {name: change(np.array(s.blocks[name]), s)})

    return corrupt


def put(index: Any, value: float) -> Callable[[AnyArray, Sample], AnyArray]:
    def change(a: AnyArray, s: Sample) -> AnyArray:
        a[index] = value
        return a

    return change


def repeat(a: AnyArray, s: Sample) -> AnyArray:
    a[1] = a[0]
    return a


def unsort(a: AnyArray, s: Sample) -> AnyArray:
    a[[0, 1]] = a[[1, 0]]
    return a


def drop(a: AnyArray, s: Sample) -> AnyArray:
    return a[:-1]


def grow_row(a: AnyArray, s: Sample) -> AnyArray:
    return np.concatenate([a, a[-1:]])


def past_sensors(a: AnyArray, s: Sample) -> AnyArray:
    a[-1] = s.ctx.n_sensors
    return a


def past_cells(a: AnyArray, s: Sample) -> AnyArray:
    a[-1] = s.ctx.n_cells
    return a


def add(index: Any, delta: int) -> Callable[[AnyArray, Sample], AnyArray]:
    def change(a: AnyArray, s: Sample) -> AnyArray:
        a[index] += delta
        return a

    return change


def not_a_receiver(a: AnyArray, s: Sample) -> AnyArray:
    """A baseline for a sensor that is not among stream.to (still sorted and in range)."""
    outsider = min(set(range(s.ctx.n_sensors)) - set(s.blocks["stream.to"].tolist()))
    return np.sort(np.concatenate([a[1:], [outsider]])).astype(I4)


def wrapped_sizes(s: Sample) -> Sample:
    """The sample with closed reports whose blocks may merge: cells 5, 6, 7, one per report,
    so that sizes that wrap around int64 keep every block strictly increasing."""
    reports = {
        "stream.closed_to": np.array([1, 1, 2], I4),
        "stream.closed_link": np.array([[0, 1], [1, 1], [0, 1]], I8),
        "stream.closed_cells": np.array([5, 6, 7], I4),
        "stream.closed_rho": np.ones((3, 2)),
    }
    return replace(s, blocks=s.blocks | reports)


def wrap(a: AnyArray, s: Sample) -> AnyArray:
    """Sizes that add up to 3 only modulo 2**64: 2**63 - 1, 2**63 - 1 and 5."""
    a[:, 1] = [2**63 - 1, 2**63 - 1, 5]
    return a


def other_kind(s: Sample, kind: int) -> int:
    return next(k for k in sorted(LAYOUTS) if k not in {c.LAYOUT.kind for c in s.expect})


def other_sensor(s: Sample, ident: int) -> int:
    return (ident + 1) % s.ctx.n_sensors


NAN, INF = float("nan"), float("inf")


def structure_cases(kind: str) -> list[Case]:
    """The header and the directory of any kind (every sample has all its blocks)."""
    return [
        Case("magic[0]", kind, lambda s, d: b"X" + d[1:], "bad-magic"),
        Case("magic[1]", kind, lambda s, d: d[:1] + b"X" + d[2:], "bad-magic"),
        Case("format=1", kind, header("format", 1), "wrong-version", "format"),
        Case("format=3", kind, header("format", 3), "wrong-version", "format"),
        Case("kind=0", kind, header("kind", 0), "unknown-kind"),
        Case("kind=5", kind, header("kind", 5), "unknown-kind"),
        Case("kind=255", kind, header("kind", 255), "unknown-kind"),
        Case("kind=another", kind, header("kind", other_kind), "unexpected-kind"),
        Case("schema=0", kind, header("schema", 0), "wrong-version", "schema"),
        Case("schema-1", kind, header("schema", lambda s, v: v - 1), "wrong-version", "schema"),
        Case("schema+1", kind, header("schema", lambda s, v: v + 1), "wrong-version", "schema"),
        Case("k+1", kind, header("k", lambda s, k: k + 1), "truncated", "block"),
        Case("k-1", kind, header("k", lambda s, k: k - 1), "malformed", "after the last"),
        Case("k=0", kind, header("k", 0), "malformed", "after the last"),
        Case("k=65535", kind, header("k", 0xFFFF), "truncated", "directory"),
        Case("bytes-cut-8", kind, cut(-8), "truncated", "block"),
        Case("bytes-trailing-8", kind, grow(bytes(8)), "malformed", "after the last"),
    ]


# the round frame's header, directory, alignment and length, field by field
FRAME_STRUCTURE = [
    Case("flags=1", "round-frame", header("flags", 1), "malformed", "flags"),
    Case("id=n", "round-frame", header("id", SMALL.n_sensors), "out-of-range", "sender"),
    Case("id=2**32-1", "round-frame", header("id", 2**32 - 1), "out-of-range", "sender"),
    Case("id=another-sensor", "round-frame", header("id", other_sensor), "impersonation"),
    Case("round=0", "round-frame", header("round", 0), "invalid", "round"),
    Case("round=1001", "round-frame", header("round", 1001), "invalid", "round"),
    Case("round=65535", "round-frame", header("round", 0xFFFF), "invalid", "round"),
    Case("entry[0].id=0", "round-frame", entry(0, "id", 0), "malformed", "unknown"),
    Case("entry.id=unlisted", "round-frame", entry(12, "id", 14), "malformed", "unknown"),
    Case("entry[-1].id=unlisted", "round-frame", entry(-1, "id", 61), "malformed", "unknown"),
    Case("entry.id=previous", "round-frame", entry(5, "id", 5), "malformed", "out of order"),
    Case("entries-swapped", "round-frame", swap_entries, "malformed", "out of order"),
    Case("entry.zero=1", "round-frame", entry(3, "zero", 1), "malformed", "reserved"),
    Case(
        "entry(stream.to_link).rows+1",
        "round-frame",
        entry_of("stream.to_link", "rows", lambda r: r + 1),
        "truncated",
        "block",
    ),
    Case(
        "entry(stream.to_link).rows-1",
        "round-frame",
        entry_of("stream.to_link", "rows", lambda r: r - 1),
        "malformed",
        "after the last",
    ),
    Case("entry[-1].rows+1", "round-frame", entry(-1, "rows", lambda r: r + 1), "truncated"),
    Case("entry.rows=10**6", "round-frame", entry(0, "rows", 10**6), "truncated", "block"),
    Case("entry.rows=2**32-1", "round-frame", entry(0, "rows", 2**32 - 1), "oversized"),
    Case(
        "entry.rows>max_rows",
        "round-frame",
        entry(0, "rows", lambda r: MOST_ROWS + 1),
        "oversized",
        "stream.cells",
        limits=Limits(max_rows=MOST_ROWS),
    ),
    Case("padding=1", "round-frame", pad_nonzero, "malformed", "padding"),
    Case("padding-removed", "round-frame", pad_removed, "truncated"),
    Case("padding-doubled", "round-frame", pad_doubled, "malformed", "after the last"),
    Case("bytes-cut-to-0", "round-frame", cut(0), "truncated", "header"),
    Case("bytes-cut-to-23", "round-frame", cut(23), "truncated", "header"),
    Case("bytes-cut-to-24", "round-frame", cut(24), "truncated", "directory"),
    Case("bytes-cut-mid-directory", "round-frame", cut(24 + 8 * 10 + 3), "truncated"),
    Case("bytes-cut-1", "round-frame", cut(-1), "truncated", "user.values"),
    Case("bytes-trailing-1", "round-frame", grow(b"\x00"), "malformed", "after the last"),
    Case(
        "bytes>max_bytes",
        "round-frame",
        grow(bytes(8)),
        "oversized",
        limits=Limits(max_bytes=len(SAMPLES["round-frame"].encode())),
    ),
]


def sorted_ids(kind: str, name: str, bound: str, partner: str, what: str = "") -> list[Case]:
    """An array that must be strictly increasing and below `bound`: repeated, swapped, past
    the bound, negative, and a row short of its partner's."""
    past = past_sensors if bound == "sensors" else past_cells
    return [
        Case(f"{name}:repeated", kind, block(name, repeat), "invalid", what or name),
        Case(f"{name}:unsorted", kind, block(name, unsort), "invalid", what or name),
        Case(
            f"{name}:={'n' if bound == 'sensors' else 'C'}",
            kind,
            block(name, past),
            "out-of-range",
            name,
        ),
        Case(f"{name}:negative", kind, block(name, put(0, -1)), "out-of-range", name),
        Case(f"{name}:row-short", kind, block(name, drop), "invalid", partner),
    ]


def in_blocks(kind: str, name: str, sizes: str) -> list[Case]:
    """Cells sorted in blocks (the first block has >= 2): repeated or swapped within it, past
    the grid, negative, and one short of what the sizes split."""
    return [
        Case(f"{name}:repeated-in-block", kind, block(name, repeat), "invalid", "within each"),
        Case(f"{name}:unsorted-in-block", kind, block(name, unsort), "invalid", "within each"),
        Case(f"{name}:=C", kind, block(name, past_cells), "out-of-range", name),
        Case(f"{name}:negative", kind, block(name, put(0, -1)), "out-of-range", name),
        Case(f"{name}:row-short", kind, block(name, drop), "invalid", f"{sizes} must split"),
    ]


def non_finite(kind: str, name: str, at: Any, partner: str) -> list[Case]:
    return [
        Case(f"{name}:nan", kind, block(name, put(at, NAN)), "non-finite", "NaN"),
        Case(f"{name}:+inf", kind, block(name, put(at, INF)), "non-finite", "NaN"),
        Case(f"{name}:-inf", kind, block(name, put(at, -INF)), "non-finite", "NaN"),
        Case(f"{name}:row-short", kind, block(name, drop), "invalid", partner),
    ]


def ids_anywhere(kind: str, name: str, partner: str) -> list[Case]:
    """Sensors in any order, repeats allowed: past n, negative, a row short of the partner."""
    return [
        Case(f"{name}:=n", kind, block(name, past_sensors), "out-of-range", name),
        Case(f"{name}:negative", kind, block(name, put(0, -1)), "out-of-range", name),
        Case(f"{name}:row-short", kind, block(name, drop), "invalid", partner),
    ]


def at_least(kind: str, name: str, at: Any, floor: int, says: str = "") -> Case:
    col = "" if isinstance(at, int) else f"[:,{at[1]}]"
    change = block(name, put(at, floor - 1))
    return Case(f"{name}{col}:={floor - 1}", kind, change, "invalid", says or name)


def frame_payload(kind: str) -> list[Case]:
    """Every block of a round frame, each broken in every way its check must catch."""
    return [
        *sorted_ids(kind, "stream.cells", "cells", "stream.cells, stream.sigma"),
        *non_finite(kind, "stream.sigma", (0, 1), "stream.cells, stream.sigma"),
        *sorted_ids(kind, "stream.to", "sensors", "stream.to, stream.to_link"),
        at_least(kind, "stream.to_link", (0, 0), 0),
        at_least(kind, "stream.to_link", (-1, 1), -1),
        Case(
            "stream.to_link:row-short",
            kind,
            block("stream.to_link", drop),
            "invalid",
            "stream.to, stream.to_link",
        ),
        *sorted_ids(kind, "stream.from", "sensors", "stream.from, stream.from_link"),
        at_least(kind, "stream.from_link", (0, 0), -1),
        at_least(kind, "stream.from_link", (1, 1), -1),
        at_least(kind, "stream.from_link", (-1, 2), -1),
        Case(
            "stream.from_link:row-short",
            kind,
            block("stream.from_link", drop),
            "invalid",
            "stream.from, stream.from_link",
        ),
        at_least(kind, "stream.upto", 0, 0),
        Case(
            "stream.upto:two-keys",
            kind,
            block("stream.upto", lambda a, _s: np.concatenate([a, a])),
            "invalid",
            "stream.upto",
        ),
        *sorted_ids(kind, "stream.base_to", "sensors", "stream.base_to, stream.base_sizes"),
        Case(
            "stream.base_to:not-a-receiver",
            kind,
            block("stream.base_to", not_a_receiver),
            "invalid",
            "receiver",
        ),
        at_least(kind, "stream.base_sizes", 0, 0),
        Case(
            "stream.base_sizes:+1",
            kind,
            block("stream.base_sizes", add(0, 1)),
            "invalid",
            "stream.base_sizes must split",
        ),
        Case(
            "stream.base_sizes:row-short",
            kind,
            block("stream.base_sizes", drop),
            "invalid",
            "stream.base_to, stream.base_sizes",
        ),
        *in_blocks(kind, "stream.base_cells", "stream.base_sizes"),
        *non_finite(kind, "stream.base", (-1, 0), "stream.base_cells, stream.base"),
        *ids_anywhere(kind, "stream.closed_to", "stream.closed_to, stream.closed_link"),
        at_least(kind, "stream.closed_link", (0, 0), 0),
        at_least(kind, "stream.closed_link", (0, 1), 0),
        Case(
            "stream.closed_link[:,1]:+1",
            kind,
            block("stream.closed_link", add((0, 1), 1)),
            "invalid",
            "must split",
        ),
        Case(
            "stream.closed_link[:,1]:wrap-int64",
            kind,
            block("stream.closed_link", wrap),
            "invalid",
            "must split",
            prepare=wrapped_sizes,
        ),
        Case(
            "stream.closed_link:row-short",
            kind,
            block("stream.closed_link", drop),
            "invalid",
            "stream.closed_to, stream.closed_link",
        ),
        *in_blocks(kind, "stream.closed_cells", "stream.closed_link"),
        *non_finite(kind, "stream.closed_rho", (1, 1), "stream.closed_cells, stream.closed_rho"),
        *ids_anywhere(kind, "stream.reclaimed_to", "stream.reclaimed_to, stream.reclaimed_epoch"),
        at_least(kind, "stream.reclaimed_epoch", -1, 0),
        *sorted_ids(kind, "paper.cells", "cells", "paper.cells, paper.degree, paper.state"),
        *non_finite(kind, "paper.degree", 0, "paper.cells, paper.degree, paper.state"),
        *non_finite(kind, "paper.state", (-1, 3), "paper.cells, paper.degree, paper.state"),
        *sorted_ids(kind, "ratio.cells", "cells", "ratio.cells, ratio.state"),
        *non_finite(kind, "ratio.state", (0, 0), "ratio.cells, ratio.state"),
        *user_section(kind),
    ]


def past_slots(a: AnyArray, s: Sample) -> AnyArray:
    a[-1, 0] = s.ctx.user_filters
    return a


def bad_name(a: AnyArray, s: Sample) -> AnyArray:
    a[0] = ord("-")
    return a


def user_section(kind: str) -> list[Case]:
    """The user filters' section: slots, sizes, cells, names and values."""
    split = "user.sections must split"
    return [
        Case(
            "user.sections:slot=F",
            kind,
            block("user.sections", past_slots),
            "out-of-range",
            "slots",
        ),
        Case(
            "user.sections:slot<0",
            kind,
            block("user.sections", put((0, 0), -1)),
            "out-of-range",
            "slots",
        ),
        Case(
            "user.sections:cells+1", kind, block("user.sections", add((0, 1), 1)), "invalid", split
        ),
        Case(
            "user.sections:arrays+1",
            kind,
            block("user.sections", add((-1, 2), 1)),
            "invalid",
            split,
        ),
        at_least(kind, "user.sections", (0, 1), 0, "user.sections"),
        Case("user.cells:=C", kind, block("user.cells", past_cells), "out-of-range", "user.cells"),
        Case(
            "user.cells:unsorted-in-block",
            kind,
            block("user.cells", unsort),
            "invalid",
            "within each",
        ),
        Case("user.cells:row-short", kind, block("user.cells", drop), "invalid", split),
        at_least(kind, "user.arrays", (0, 1), 1, "user.arrays"),
        at_least(kind, "user.arrays", (0, 2), 0, "user.arrays"),
        at_least(kind, "user.arrays", (0, 0), 1, "user.arrays"),
        Case(
            "user.arrays:name+1",
            kind,
            block("user.arrays", add((0, 0), 1)),
            "invalid",
            "user.names",
        ),
        Case("user.names:-", kind, block("user.names", bad_name), "invalid", "ASCII"),
        Case("user.names:row-short", kind, block("user.names", drop), "invalid", "user.names"),
        Case("user.values:nan", kind, block("user.values", put(0, NAN)), "non-finite", "NaN"),
        Case("user.values:row-short", kind, block("user.values", drop), "invalid", "user.values"),
        Case("user.ints:row-short", kind, block("user.ints", drop), "invalid", "user.ints"),
        Case(
            "user.arrays:kind=2",
            kind,
            block("user.arrays", put((-1, 3), 2)),
            "invalid",
            "kind",
        ),
        Case(
            "user.arrays:rows+1",
            kind,
            block("user.arrays", add((-1, 2), 1)),
            "invalid",
            "rows x columns",
        ),
    ]


def variances(kind: str, name: str, partner: str) -> list[Case]:
    return [
        Case(f"{name}:0", kind, block(name, put(0, 0.0)), "invalid", "positive"),
        Case(f"{name}:-0.0", kind, block(name, put(0, -0.0)), "invalid", "positive"),
        Case(f"{name}:negative", kind, block(name, put(-1, -0.5)), "invalid", "positive"),
        *non_finite(kind, name, 1, partner),
    ]


def position(kind: str, name: str) -> list[Case]:
    return [
        Case(f"{name}:dims-1", kind, block(name, drop), "out-of-range", f"{name} has"),
        Case(f"{name}:dims+1", kind, block(name, grow_row), "out-of-range", f"{name} has"),
        Case(f"{name}:nan", kind, block(name, put(0, NAN)), "non-finite", "NaN"),
        Case(f"{name}:-inf", kind, block(name, put(-1, -INF)), "non-finite", "NaN"),
    ]


TICK_ROWS = "cells, values, variances"
SIZES = "a message inside is a multiple of 8 bytes, 24 at least"
OTHER_KINDS = [
    Case("id=n", "tick", header("id", SMALL.n_sensors), "out-of-range", "sensor"),
    Case("degree=1", "tick", header("degree", 1), "invalid", "degree"),
    *sorted_ids("tick", "cells", "cells", TICK_ROWS),
    *position("tick", "q"),
    *position("tick", "p"),
    *non_finite("tick", "values", -1, TICK_ROWS),
    *variances("tick", "variances", TICK_ROWS),
    Case("id=n", "control", header("id", SMALL.n_sensors), "out-of-range", "sender"),
    Case("id=another-sensor", "control", header("id", other_sensor), "impersonation"),
    Case("degree=1", "control", header("degree", 1), "invalid", "degree"),
    *position("control", "u"),
    Case("id=n", "beacon", header("id", SMALL.n_sensors), "out-of-range", "sender"),
    Case("id=another-sensor", "beacon", header("id", other_sensor), "impersonation"),
    Case("round=1", "beacon", header("round", 1), "invalid", "round 0"),
    Case("degree=1", "beacon", header("degree", 1), "invalid", "degree"),
    *position("beacon", "q"),
    *position("beacon", "p"),
    *sorted_ids("beacon", "paper.cells", "cells", "paper.cells, paper.variances"),
    *variances("beacon", "paper.variances", "paper.cells, paper.variances"),
    *user_section("beacon"),
    Case("id=1", "batch", header("id", 1), "invalid", "0 in a batch"),
    Case("ids:unsorted", "batch", block("ids", unsort), "invalid", "sorted"),
    *ids_anywhere("batch", "ids", "ids, sizes"),
    Case("sizes:+1", "batch", block("sizes", add(0, 1)), "invalid", SIZES),
    Case("sizes:=16", "batch", block("sizes", put(0, 16)), "invalid", SIZES),
    Case("sizes:+8", "batch", block("sizes", add(-1, 8)), "invalid", "add up"),
    Case("sizes:row-short", "batch", block("sizes", drop), "invalid", "ids, sizes"),
    Case("data:8-short", "batch", block("data", lambda a, s: a[:-8]), "invalid", "add up"),
    Case("id=1", "delivery", header("id", 1), "invalid", "0 in a batch"),
    *sorted_ids("delivery", "senders", "sensors", "senders, sizes"),
    Case("sizes:+1", "delivery", block("sizes", add(0, 1)), "invalid", SIZES),
    Case("sizes:=16", "delivery", block("sizes", put(0, 16)), "invalid", SIZES),
    Case("sizes:+8", "delivery", block("sizes", add(-1, 8)), "invalid", "add up"),
    Case("frames:8-short", "delivery", block("frames", lambda a, s: a[:-8]), "invalid", "add up"),
    *sorted_ids("delivery", "receivers", "sensors", "receivers, counts"),
    at_least("delivery", "counts", 0, 0),
    Case("counts:+1", "delivery", block("counts", add(0, 1)), "invalid", "counts must split"),
    Case(
        "picks:=frames",
        "delivery",
        block("picks", lambda a, s: put(-1, len(s.blocks["senders"]))(a, s)),
        "out-of-range",
        "picks",
    ),
    Case("picks:negative", "delivery", block("picks", put(0, -1)), "out-of-range", "picks"),
    Case("picks:repeated-in-block", "delivery", block("picks", repeat), "invalid", "within"),
    Case("picks:unsorted-in-block", "delivery", block("picks", unsort), "invalid", "within"),
    Case("picks:row-short", "delivery", block("picks", drop), "invalid", "counts must split"),
]

CASES = [
    *[c for kind in MAKERS for c in structure_cases(kind)],
    *FRAME_STRUCTURE,
    *frame_payload("round-frame"),
    *frame_payload("round-frame-long"),
    *OTHER_KINDS,
]


def test_the_cases_have_unique_names_and_cover_every_block_of_a_round_frame() -> None:
    names = [f"{c.sample}/{c.name}" for c in CASES]
    assert len(names) == len(set(names))
    broken = {c.name.split(":")[0] for c in CASES if c.sample == "round-frame"}
    assert set(RoundFrame.LAYOUT.by_name) <= broken


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c.sample}/{c.name}")
def test_each_field_corrupted_alone_is_refused_for_its_reason(case: Case) -> None:
    s = SAMPLES[case.sample]
    if case.prepare is not None:
        s = case.prepare(s)
    good = s.encode()
    log = Verdicts()
    # the same check, with the same limits, takes the message as it was ...
    taken = accept(good, s.expect, s.ctx, log, sender=s.sender, limits=case.limits)
    assert taken is not None, log.details
    bad = case.corrupt(s, good)
    assert bad != good
    # ... and refuses it with one field broken, counted under the reason that names it
    assert accept(bad, s.expect, s.ctx, log, sender=s.sender, limits=case.limits) is None
    assert dict(log.counts) == {case.reason: 1}, log.details
    assert case.says in log.details[0]


def zero_row_entries() -> list[Any]:
    """Every block of every kind (stream.to or stream.from with 0 rows and its link block
    absent once raised a KeyError out of RoundFrame._check)."""
    return [
        pytest.param(cls, b.id, id=f"{cls.__name__}/{b.name}")
        for cls in DOC
        for b in cls.LAYOUT.order
    ]


@pytest.mark.parametrize(("cls", "block_id"), zero_row_entries())
def test_a_directory_entry_with_no_rows_gets_a_verdict_not_a_crash(
    cls: type[WireMessage], block_id: int
) -> None:
    # the encoder leaves an empty block out; a sender may still list one with 0 rows
    head = struct.pack(HEAD, b"CS", 2, cls.LAYOUT.kind, VERSION[cls], 0, 1, 3, 0, 11, 2, 4)
    data = head + struct.pack("<HHI", block_id, 0, 0)
    expect = (Beacon, RoundFrame) if cls in (Beacon, RoundFrame) else (cls,)
    log = RejectLog("t")
    accept(data, expect, SMALL, log)
    assert set(log.counts) <= DOCUMENTED, dict(log.counts)


@pytest.mark.parametrize("view", [bytes, memoryview])
def test_a_padding_byte_that_is_not_0_is_refused_in_bytes_and_in_a_view(view: Any) -> None:
    s = SAMPLES["round-frame"]
    good = s.encode()
    read(view(good), s.expect, s.ctx)
    lo, hi = padded(good)
    for at in range(lo, hi):
        bad = good[:at] + b"\x80" + good[at + 1 :]
        with pytest.raises(Rejected, match="padding") as caught:
            read(view(bad), s.expect, s.ctx)
        assert caught.value.reason == "malformed"


def test_cell_counts_that_add_up_only_modulo_2_to_the_64_are_refused_on_the_numpy_path() -> None:
    # 70 reports (the long path of the check): 2 * (2**63 - 1) + 68 is 66 modulo 2**64
    counts = np.array([2**63 - 1, 2**63 - 1] + [1] * 68, I8)
    blocks = {
        "stream.closed_to": np.arange(70, dtype=I4) % SMALL.n_sensors,
        "stream.closed_link": np.stack([np.zeros(70, I8), counts], axis=1),
        "stream.closed_cells": np.arange(66, dtype=I4),
        "stream.closed_rho": np.ones((66, 2)),
    }
    assert int(counts.sum()) == 66  # as int64 sums them
    frame = RoundFrame(1, 3, blocks, round_=1, degree=2)
    with pytest.raises(Rejected, match="must split") as caught:
        read(frame.encode(), (RoundFrame,), SMALL)
    assert caught.value.reason == "invalid"


# -- random changes to valid messages -----------------------------------------------------------


def consume(s: Sample, data: bytes, log: RejectLog) -> bool:
    """What the hot path does with bytes that came as `s` would: accept them, and take each
    message a batch carries (as a host takes its ticks) or a delivery brings (as a host takes
    its sensors' frames, each checked once). True if the outer message was accepted."""
    msg = accept(data, s.expect, s.ctx, log, sender=s.sender)
    if isinstance(msg, Batch):
        for _, raw in msg.messages():
            accept(raw, TickMsg, s.ctx, log)
    elif isinstance(msg, Delivery):
        shared = SharedFrames(s.ctx)
        for _, heard in msg.bundles():
            for sender, raw in heard:
                shared.take(raw, sender, log, "fuzz")
    return msg is not None


def test_random_changes_to_valid_messages_get_a_documented_verdict_and_reach_every_check() -> None:
    rng = np.random.default_rng(12)
    seen: Counter[str] = Counter()
    for kind in MAKERS:
        for seed in range(4):
            s = sample(kind, 1000 + seed, big=seed == 3)
            good = s.encode()
            for _ in range(60):
                log = Counts("fuzz")
                if consume(s, mutate(rng, good), log):
                    seen["accepted"] += 1
                # decoding never raises anything but Rejected (accept counts any other
                # exception under "decoder-error", which is no documented reason)
                assert set(log.counts) <= DOCUMENTED, dict(log.counts)
                seen.update(log.counts)
    # the changes get past the magic number: every check down to the values' is reached
    for reason in ["malformed", "truncated", "oversized", "invalid", "out-of-range"]:
        assert seen[reason] >= 20, seen
    assert seen["non-finite"] >= 5, seen
    assert seen["accepted"] >= 50, seen  # a changed float or tick is still a valid message


# -- containers ---------------------------------------------------------------------------------


def frame(sender: int = 3, round_: int = 2) -> bytes:
    s = sample("round-frame", 5)
    return replace(s, ident=sender, round=round_).encode()


CTX = Context(n_sensors=20, n_cells=625, dims=2)


def test_a_batch_carries_its_messages_sorted_by_sensor_and_unchanged() -> None:
    frames = [(4, frame(sender=4)), (2, frame(sender=2)), (2, frame(sender=2, round_=3))]
    got = read(batch(frames), (Batch,), CTX)
    assert [(i, bytes(raw)) for i, raw in got.messages()] == sorted(frames, key=lambda f: f[0])


def test_sizes_that_move_a_cut_but_keep_the_sum_are_caught_by_the_messages_checks() -> None:
    data = batch([(2, frame(sender=2)), (4, frame(sender=4))])
    good = read(data, (Batch,), CTX)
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
