"""Many beacons and round frames at once: read and checked as a batch, written from a table.

A host's `Batch` (at the radio) and a `Delivery` (at a host) carry frames end to end. Parsed
and checked one at a time (`protocol.frames.read`), a frame costs a few dozen Python calls: its
header, each block of its directory, each rule of its check. Here the headers and directories
of all the frames are read with a few numpy calls, each rule is checked column by column for
all of them, and the frames that pass come out as tables (`protocol.frame_table`), one per
kind. `write_frames` goes the other way: a table's frames laid out in the wire format
(`protocol.wire`) in one buffer.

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
from coopsense.protocol.frame_table import Column, FrameTable
from coopsense.protocol.frames import Batch, Beacon, Delivery, RoundFrame
from coopsense.protocol.wire import DEFAULT_LIMITS, Layout, Limits, encode
from coopsense.protocol.wire_kernels import (
    bad_blocks,
    bad_floats,
    bad_floor,
    bad_ids,
    bad_subset,
    gather,
    parse_directories,
    parse_headers,
    scatter,
    write_entries,
    write_headers,
)

AnyArray = NDArray[Any]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
Bytes = NDArray[np.uint8]

HEADER = np.dtype(
    [
        ("magic", "S2"), ("format", "u1"), ("kind", "u1"), ("version", "u1"), ("flags", "u1"),
        ("k", "<u2"), ("ident", "<u4"), ("incarnation", "<u4"), ("tick", "<u4"),
        ("round", "<u2"), ("degree", "<u2"),
    ]
)  # fmt: skip
ENTRY = np.dtype([("id", "<u2"), ("zero", "<u2"), ("rows", "<u4")])
KINDS: tuple[type[Beacon] | type[RoundFrame], ...] = (Beacon, RoundFrame)
_AT = np.arange(HEADER.itemsize, dtype=np.int64)
_ENTRY_AT = np.arange(ENTRY.itemsize, dtype=np.int64)


def _row_bytes(layout: Layout) -> IntArray:
    """Bytes per row of each block id of a layout (-1: no such block)."""
    table = np.full(1 << 16, -1, dtype=np.int64)
    for b in layout.order:
        table[b.id] = b.row_bytes
    return table


_ROW_BYTES = {cls.LAYOUT.kind: _row_bytes(cls.LAYOUT) for cls in KINDS}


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
    layout = cls.LAYOUT
    head = np.zeros((len(starts), 6), dtype=np.int64)
    ok = parse_headers(data, starts, sizes, layout.kind, layout.version, limits.max_bytes, head)
    owner, block, offset, rows = parse_directories(
        data, starts, sizes, head, ok, _ROW_BYTES[layout.kind], limits.max_rows
    )
    passed = np.flatnonzero(ok)
    local = np.cumsum(ok) - 1  # message -> its row in the table
    columns = _columns(layout, data, block, local[owner], offset, rows, len(passed))
    h = head[passed]
    table = FrameTable(layout, h[:, 1], h[:, 2], h[:, 3], h[:, 4], h[:, 5], columns)
    fail = _check(cls, table, ctx)
    if fail.any():
        keep = np.flatnonzero(~fail)
        return passed[keep], table.take(keep)
    return passed, table


def _columns(
    layout: Layout,
    data: Bytes,
    block: IntArray,
    frame: IntArray,
    offset: IntArray,
    rows: IntArray,
    f: int,
) -> dict[str, Column]:
    """Each block's rows of the accepted frames (`frame[k]`: entry k's row in the table), end
    to end."""
    out: dict[str, Column] = {}
    if not len(block):
        return out
    order = np.argsort(block, kind="stable")  # by block, each block's frame by frame
    ids, first = np.unique(block[order], return_index=True)
    bounds = np.append(first, len(order)).tolist()
    for j, bid in enumerate(ids.tolist()):
        b = layout.by_id[bid]
        mine = order[bounds[j] : bounds[j + 1]]
        starts = np.zeros(f + 1, dtype=np.int64)
        starts[frame[mine] + 1] = rows[mine]
        np.cumsum(starts, out=starts)
        values = gather(data, offset[mine], rows[mine] * b.row_bytes).view(b.np_dtype)
        out[b.name] = Column(values.reshape(-1, b.width) if b.width > 1 else values, starts)
    return out


# -- the checks, column by column ---------------------------------------------------------------


class _Verdict:
    """The frames of a table that failed a rule so far. A rule on a block no frame carries is
    one that every frame keeps (its rows are none)."""

    def __init__(self, table: FrameTable, ctx: Context) -> None:
        self.table, self.ctx = table, ctx
        self.fail = np.zeros(len(table), dtype=bool)
        self.present = {n for n, c in table.columns.items() if c.starts[-1]}

    def frames(self, bad: BoolArray) -> None:
        self.fail |= bad

    def counts(self, *names: str) -> None:
        """These blocks have equal rows in every frame."""
        have = [n for n in names if n in self.present]
        if not have:
            return
        c = self.table.columns[have[0]].counts
        for name in names:
            if name != have[0]:
                self.fail |= self.table.column(name).counts != c

    def ids(self, name: str, bound: int, *, strict: bool = True) -> None:
        """In [0, bound), and (`strict`) strictly increasing within each frame."""
        if name in self.present:
            col = self.table.columns[name]
            self.fail |= bad_ids(col.values.astype(np.int64), col.starts, bound, strict)

    def least(self, name: str, low: int) -> None:
        if name in self.present:
            col = self.table.columns[name]
            values = col.values.astype(np.int64).reshape(-1)
            width = values.size // max(len(col.values), 1)
            self.fail |= bad_floor(values, col.starts * width, low)

    def floats(self, name: str, *, positive: bool = False) -> None:
        if name in self.present:
            col = self.table.columns[name]
            values = np.ascontiguousarray(col.values).reshape(-1)
            width = values.size // max(len(col.values), 1)
            self.fail |= bad_floats(values, col.starts * width, positive)

    def in_blocks(self, name: str, sizes: Column, bound: int, column: int = -1) -> None:
        """Column `name` split, frame by frame, into blocks of `sizes` (of column `column` of
        its rows, or its values if -1): each size at least 0 and at most the frame's rows, the
        sizes adding up to them, the values in [0, bound) and strictly increasing within each
        block."""
        col = self.table.column(name)
        values = sizes.values if column < 0 else sizes.values[:, column]
        self.fail |= bad_blocks(
            col.values.astype(np.int64), col.starts, values.astype(np.int64), sizes.starts, bound
        )


def _check(cls: type[Beacon] | type[RoundFrame], table: FrameTable, ctx: Context) -> BoolArray:
    """Which frames of a parsed table break their kind's rules (`RoundFrame._check`,
    `Beacon._check`, and no NaN or infinity in a float block)."""
    v = _Verdict(table, ctx)
    v.frames((table.sender < 0) | (table.sender >= ctx.n_sensors))
    for b in cls.LAYOUT.order:
        if b.np_dtype == np.float64:
            v.floats(b.name)
    if cls is Beacon:
        _check_beacon(v)
    else:
        _check_round(v)
    if not v.present.isdisjoint(user_arrays.BLOCKS):
        _check_users(cls, v)
    return v.fail


def _check_beacon(v: _Verdict) -> None:
    t, ctx = v.table, v.ctx
    v.frames((t.round != 0) | (t.degree != 0))
    v.frames((t.column("q").counts != ctx.dims) | (t.column("p").counts != ctx.dims))
    v.counts("paper.cells", "paper.variances")
    v.ids("paper.cells", ctx.n_cells)
    v.floats("paper.variances", positive=True)


def _check_round(v: _Verdict) -> None:
    t, ctx = v.table, v.ctx
    n, c = ctx.n_sensors, ctx.n_cells
    v.frames((t.round < 1) | (t.round > 1000))
    v.counts("stream.cells", "stream.sigma")
    v.ids("stream.cells", c)
    v.counts("stream.to", "stream.to_link")
    v.ids("stream.to", n)
    if "stream.to_link" in v.present:
        link = t.columns["stream.to_link"]
        starts = link.starts
        v.fail |= bad_floor(np.ascontiguousarray(link.values[:, 0]), starts, 0)
        v.fail |= bad_floor(np.ascontiguousarray(link.values[:, 1]), starts, -1)
    v.counts("stream.from", "stream.from_link")
    v.ids("stream.from", n)
    v.least("stream.from_link", -1)
    if not v.present.isdisjoint(_BASE_BLOCKS):
        v.counts("stream.base_to", "stream.base_sizes")
        v.ids("stream.base_to", n)
        v.least("stream.base_sizes", 0)
        v.in_blocks("stream.base_cells", t.column("stream.base_sizes"), c)
        v.counts("stream.base_cells", "stream.base")
        base_to, to = t.column("stream.base_to"), t.column("stream.to")
        v.fail |= bad_subset(
            base_to.values.astype(np.int64), base_to.starts, to.values.astype(np.int64), to.starts
        )
    if not v.present.isdisjoint(_CLOSED_BLOCKS):
        v.counts("stream.closed_to", "stream.closed_link")
        v.ids("stream.closed_to", n, strict=False)
        v.least("stream.closed_link", 0)
        closed = t.column("stream.closed_link")
        if len(closed.values):
            v.in_blocks("stream.closed_cells", closed, c, column=1)
        else:
            v.counts("stream.closed_cells", "stream.closed_link")
        v.counts("stream.closed_cells", "stream.closed_rho")
    v.counts("stream.reclaimed_to", "stream.reclaimed_epoch")
    v.ids("stream.reclaimed_to", n, strict=False)
    v.least("stream.reclaimed_epoch", 0)
    v.ids("paper.cells", c)
    v.counts("paper.cells", "paper.degree", "paper.state")
    v.ids("ratio.cells", c)
    v.counts("ratio.cells", "ratio.state")


_BASE_BLOCKS = frozenset(
    ("stream.base_to", "stream.base_sizes", "stream.base_cells", "stream.base")
)
_CLOSED_BLOCKS = frozenset(
    ("stream.closed_to", "stream.closed_link", "stream.closed_cells", "stream.closed_rho")
)


def _check_users(cls: type[Beacon] | type[RoundFrame], v: _Verdict) -> None:
    """The user filters' sections, frame by frame (`user_arrays.check`): few frames carry one."""
    t = v.table
    empty = {b: cls.LAYOUT.by_name[b].empty for b in user_arrays.BLOCKS}
    for k in np.flatnonzero(~v.fail).tolist():
        blocks = {b: t.column(b).of(k) for b in user_arrays.BLOCKS if b in t.columns}
        if not any(len(a) for a in blocks.values()):
            continue
        try:
            user_arrays.check({b: a for b, a in blocks.items() if len(a)}, empty, v.ctx)
        except Rejected:
            v.fail[k] = True


# -- writing ------------------------------------------------------------------------------------


def write_frames(table: FrameTable) -> tuple[bytes, IntArray]:
    """The table's frames in the wire format, end to end, and each one's size: the bytes
    `WireMessage.encode` makes of each (empty blocks left out); raises ValueError if a header
    field does not fit its width, as `encode` does."""
    layout = table.layout
    f = len(table)
    blocks = [b for b in layout.order if b.name in table.columns]
    cols = [table.columns[b.name] for b in blocks]
    counts = np.zeros((f, len(blocks)), dtype=np.int64)
    for j, c in enumerate(cols):
        counts[:, j] = c.counts
    row_bytes = np.array([b.row_bytes for b in blocks], dtype=np.int64)
    nbytes = counts * row_bytes
    padded = (nbytes + 7) & ~np.int64(7)
    present = counts > 0
    k = present.sum(axis=1)
    sizes = HEADER.itemsize + 8 * k + padded.sum(axis=1)
    offsets = np.zeros(f + 1, dtype=np.int64)
    np.cumsum(sizes, out=offsets[1:])
    buf = np.zeros(int(offsets[-1]), dtype=np.uint8)
    fields = np.array([table.sender, table.incarnation, table.tick, table.round, table.degree],
                      dtype=np.int64).reshape(5, f)  # fmt: skip
    if not write_headers(buf, offsets, layout.kind, layout.version, k, fields):
        raise ValueError("id, incarnation and tick must fit in 32 bits, round and degree in 16")
    frame, which = np.nonzero(present)  # the entries, frame by frame, each's blocks by id
    rank = np.cumsum(present, axis=1)[frame, which] - 1
    ids = np.array([b.id for b in blocks], dtype=np.int64)
    write_entries(
        buf, offsets[frame] + HEADER.itemsize + 8 * rank, ids[which], counts[frame, which]
    )
    block_at = (
        offsets[:-1, None] + HEADER.itemsize + 8 * k[:, None] + np.cumsum(padded, axis=1) - padded
    )
    for j, (b, c) in enumerate(zip(blocks, cols, strict=True)):
        raw = np.ascontiguousarray(c.values, dtype=b.np_dtype).view(np.uint8).reshape(-1)
        mine = np.flatnonzero(present[:, j])
        scatter(buf, block_at[mine, j], raw, c.starts[mine] * b.row_bytes, nbytes[mine, j])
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
