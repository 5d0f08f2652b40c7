"""Many beacons and round frames at once: read and checked as a batch, written from a table.

A host's `Batch` (at the radio) and a `Delivery` (at a host) carry frames end to end. Parsed
and checked one at a time (`protocol.frames.read`), a frame costs a few dozen Python calls: its
header, each block of its directory, each rule of its check. Here the messages of one kind are
read in one compiled pass (`wire_kernels.read_blocks`: headers, directories, and each block's
rows laid out end to end), every rule is checked for all of them in another
(`protocol.frame_rules`), and the frames that pass come out as tables
(`protocol.frame_table`), one per kind. `write_frames` goes the other way: a table's frames
laid out in the wire format (`protocol.wire`) in one buffer.

The rules are `protocol.frames`' and `protocol.wire`'s (the one-frame check is their statement,
and what names a rejected frame's reason): a frame this batch accepts, the one-frame check
accepts, and the other way round (`tests/protocol/test_frame_batch.py` holds the two equal over
every way a frame can be bad that the fuzz tests know). A frame it refuses is given to the
one-frame check, for its reason.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import pairwise
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopsense.protocol import user_arrays
from coopsense.protocol.checks import Context, Rejected
from coopsense.protocol.frame_rules import (
    BEACON_BLOCKS,
    ROUND_BLOCKS,
    beacon_failures,
    round_failures,
)
from coopsense.protocol.frame_table import Column, FrameTable
from coopsense.protocol.frames import Batch, Beacon, Delivery, RoundFrame
from coopsense.protocol.wire import DEFAULT_LIMITS, Limits, encode
from coopsense.protocol.wire_kernels import read_blocks, write_blocks

AnyArray = NDArray[Any]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
Bytes = NDArray[np.uint8]

KINDS: tuple[type[Beacon] | type[RoundFrame], ...] = (Beacon, RoundFrame)


@dataclass(frozen=True)
class _Spec:
    """How a kind's blocks are laid out when read (`wire_kernels.read_blocks`): slot j is
    block layout.order[j]."""

    row_bytes: IntArray  # by block id: bytes a row (-1: no such block)
    slot_of: IntArray  # by block id: its slot
    slot_bytes: IntArray  # by slot: bytes a row
    rules_at: IntArray  # the slots of the blocks its rules read (`protocol.frame_rules`)


def _spec(cls: type[Beacon] | type[RoundFrame]) -> _Spec:
    layout = cls.LAYOUT
    row_bytes = np.full(1 << 16, -1, dtype=np.int64)
    slot_of = np.full(1 << 16, -1, dtype=np.int64)
    for j, b in enumerate(layout.order):
        row_bytes[b.id], slot_of[b.id] = b.row_bytes, j
    names = ROUND_BLOCKS if cls is RoundFrame else BEACON_BLOCKS
    slot = {b.name: j for j, b in enumerate(layout.order)}
    return _Spec(
        row_bytes,
        slot_of,
        np.array([b.row_bytes for b in layout.order], dtype=np.int64),
        np.array([slot[name] for name in names], dtype=np.int64),
    )


_SPECS = {cls.LAYOUT.kind: _spec(cls) for cls in KINDS}


@dataclass
class FramesRead:
    """What `read_frames` made of M messages: each one's kind and verdict, and for each kind
    the table of the accepted ones (in message order) with where each came from."""

    kind: IntArray  # (M,) its kind byte (0 where not even a header)
    ok: BoolArray  # (M,) accepted
    tables: dict[int, tuple[IntArray, FrameTable]]  # kind -> (message indices, table)


def read_frames(
    data: Bytes,
    starts: IntArray,
    sizes: IntArray,
    ctx: Context,
    limits: Limits = DEFAULT_LIMITS,
) -> FramesRead:
    """Read and check the messages data[starts[k] : starts[k] + sizes[k]], each a beacon or a
    round frame: the structure (`protocol.wire.parse`), then every value against the swarm
    (the frame kind's check)."""
    m = len(starts)
    kind = np.zeros(m, dtype=np.int64)
    if m:
        has = np.flatnonzero(sizes >= 4)
        kind[has] = data[starts[has] + 3]
    ok = np.zeros(m, dtype=bool)
    tables: dict[int, tuple[IntArray, FrameTable]] = {}
    for cls in KINDS:
        mine = np.flatnonzero(kind == cls.LAYOUT.kind)
        if not len(mine):
            continue
        passed, table = _read_kind(cls, data, starts[mine], sizes[mine], ctx, limits)
        ok[mine[passed]] = True
        tables[cls.LAYOUT.kind] = (mine[passed], table)
    return FramesRead(kind, ok, tables)


def _read_kind(
    cls: type[Beacon] | type[RoundFrame],
    data: Bytes,
    starts: IntArray,
    sizes: IntArray,
    ctx: Context,
    limits: Limits,
) -> tuple[IntArray, FrameTable]:
    """Messages of one kind: which pass (their indices), and the table of those that do."""
    layout, spec = cls.LAYOUT, _SPECS[cls.LAYOUT.kind]
    head, ok, rows_at, has, byte_at, buf = read_blocks(
        data, starts, sizes, layout.kind, layout.version, limits.max_bytes, spec.row_bytes,
        spec.slot_of, spec.slot_bytes, limits.max_rows,
    )  # fmt: skip
    passed = np.flatnonzero(ok)
    columns: dict[str, Column] = {}
    for j in np.flatnonzero(has).tolist():
        b = layout.order[j]
        a = int(byte_at[j])
        values = buf[a : a + int(rows_at[j, -1]) * b.row_bytes].view(b.np_dtype)
        columns[b.name] = Column(values.reshape(-1, b.width) if b.width > 1 else values, rows_at[j])
    h = head[passed]
    table = FrameTable(layout, h[:, 1], h[:, 2], h[:, 3], h[:, 4], h[:, 5], columns)
    if cls is RoundFrame:
        fail = round_failures(
            buf, byte_at, rows_at, spec.rules_at, table.sender, table.round,
            ctx.n_sensors, ctx.n_cells,
        )  # fmt: skip
    else:
        fail = beacon_failures(
            buf, byte_at, rows_at, spec.rules_at, (table.sender, table.round, table.degree),
            ctx.n_sensors, ctx.n_cells, ctx.dims,
        )  # fmt: skip
    if any(name in columns for name in user_arrays.BLOCKS):
        _check_users(cls, table, ctx, fail)
    if fail.any():
        keep = np.flatnonzero(~fail)
        return passed[keep], table.take(keep)
    return passed, table


def _check_users(
    cls: type[Beacon] | type[RoundFrame], t: FrameTable, ctx: Context, fail: BoolArray
) -> None:
    """The user filters' sections, frame by frame (`user_arrays.check`): few frames carry one.
    Marks the frames that break them in `fail`."""
    empty = {b: cls.LAYOUT.by_name[b].empty for b in user_arrays.BLOCKS}
    for k in np.flatnonzero(~fail).tolist():
        blocks = {b: t.column(b).of(k) for b in user_arrays.BLOCKS if b in t.columns}
        if not any(len(a) for a in blocks.values()):
            continue
        try:
            user_arrays.check({b: a for b, a in blocks.items() if len(a)}, empty, ctx)
        except Rejected:
            fail[k] = True


# -- writing ------------------------------------------------------------------------------------


def write_frames(table: FrameTable) -> tuple[bytes, IntArray]:
    """The table's frames in the wire format, end to end, and each one's size: the bytes
    `WireMessage.encode` makes of each (empty blocks left out); raises ValueError if a header
    field does not fit its width, as `encode` does."""
    layout = table.layout
    blocks = [b for b in layout.order if b.name in table.columns]  # ids ascending
    cols = [table.columns[b.name] for b in blocks]
    raws = [np.ascontiguousarray(c.values, dtype=b.np_dtype).reshape(-1).view(np.uint8)
            for b, c in zip(blocks, cols, strict=True)]  # fmt: skip
    src_at = np.zeros(len(raws) + 1, dtype=np.int64)
    np.cumsum([len(r) for r in raws], out=src_at[1:])
    fields = np.array([table.sender, table.incarnation, table.tick, table.round, table.degree],
                      dtype=np.int64).reshape(5, len(table))  # fmt: skip
    buf, sizes, fits = write_blocks(
        layout.kind, layout.version, fields,
        np.array([b.id for b in blocks], dtype=np.int64),
        np.array([b.row_bytes for b in blocks], dtype=np.int64),
        np.array([c.starts for c in cols], dtype=np.int64).reshape(len(cols), len(table) + 1),
        np.concatenate(raws) if raws else np.zeros(0, dtype=np.uint8), src_at,
    )  # fmt: skip
    if not fits:
        raise ValueError("id, incarnation and tick must fit in 32 bits, round and degree in 16")
    return buf.tobytes(), sizes


def cut(data: bytes, sizes: IntArray) -> list[memoryview]:
    """Each message of `data` (end to end, of `sizes`) as a view."""
    view = memoryview(data)
    at = np.concatenate([[0], np.cumsum(sizes)]).tolist()
    return [view[a:b] for a, b in pairwise(at)]


def batch_bytes(parts: Sequence[tuple[IntArray, bytes, IntArray]]) -> bytes:
    """The bytes of a `Batch` of messages given as (senders, their bytes end to end, their
    sizes) parts, sorted by sender (stable: a sender's messages keep their order)."""
    ids = np.concatenate([p[0] for p in parts]).astype(np.int64)
    sizes = np.concatenate([p[2] for p in parts]).astype(np.int64)
    data = b"".join(p[1] for p in parts)
    if len(ids) > 1 and bool((ids[1:] < ids[:-1]).any()):
        order = np.argsort(ids, kind="stable")
        at = np.concatenate([[0], np.cumsum(sizes)])
        view = memoryview(data)
        data = b"".join(view[at[k] : at[k + 1]] for k in order.tolist())
        ids, sizes = ids[order], sizes[order]
    blocks = {
        "ids": ids.astype("<i4"),
        "sizes": sizes.astype("<i4"),
        "data": np.frombuffer(data, dtype=np.uint8),
    }
    return encode(Batch.LAYOUT, 0, 0, 0, 0, 0, blocks)


def starts_of(sizes: IntArray) -> IntArray:
    """Where each of messages of `sizes`, end to end, starts."""
    out = np.zeros(len(sizes), dtype=np.int64)
    if len(sizes) > 1:
        np.cumsum(sizes[:-1], out=out[1:])
    return out


def delivery_bytes(
    tick: int,
    round_: int,
    receivers: IntArray,
    dst: IntArray,
    src: IntArray,
    frames: Mapping[int, bytes],
) -> bytes:
    """The bytes of a `Delivery` to one host: `receivers` (its live ones, ascending, each
    with or without frames) and who heard whom (dst[k] heard src[k], sorted by receiver, then
    sender), every frame heard once; `protocol.frames.delivery`, from arrays."""
    senders = np.unique(src)
    data = [frames[s] for s in senders.tolist()]
    blocks = {
        "senders": senders.astype("<i4"),
        "sizes": np.array([len(d) for d in data], dtype="<i4"),
        "frames": np.frombuffer(b"".join(data), dtype=np.uint8),
        "receivers": receivers.astype("<i4"),
        "counts": (
            np.searchsorted(dst, receivers, side="right") - np.searchsorted(dst, receivers)
        ).astype("<i4"),
        "picks": np.searchsorted(senders, src).astype("<i4"),
    }
    return encode(Delivery.LAYOUT, 0, 0, tick, round_, 0, blocks)
