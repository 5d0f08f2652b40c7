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
from coopsense.protocol.frame_table import Column, FrameTable, expand
from coopsense.protocol.frames import Batch, Beacon, Delivery, RoundFrame
from coopsense.protocol.wire import DEFAULT_LIMITS, FORMAT, MAGIC, Layout, Limits, encode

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
    ok = (sizes >= HEADER.itemsize) & (sizes <= limits.max_bytes)
    head = np.zeros(m, dtype=HEADER)
    if ok.any():
        at = np.flatnonzero(ok)
        head[at] = data[(starts[at, None] + _AT).reshape(-1)].view(HEADER)
    kind = head["kind"].astype(np.int64)
    ok &= (head["magic"] == MAGIC) & (head["format"] == FORMAT) & (head["flags"] == 0)
    versions = {cls.LAYOUT.kind: cls.LAYOUT.version for cls in KINDS}
    ok &= np.isin(kind, list(versions))
    for k, version in versions.items():
        ok &= (kind != k) | (head["version"] == version)
    tables: dict[int, tuple[IntArray, FrameTable]] = {}
    for cls in KINDS:
        mine = np.flatnonzero(ok & (kind == cls.LAYOUT.kind))
        if not len(mine):
            continue
        passed, table = _read_kind(cls, data, starts[mine], sizes[mine], head[mine], ctx, limits)
        ok[mine[~passed]] = False
        tables[cls.LAYOUT.kind] = (mine[passed], table)
    return FramesRead(kind, ok, tables)


def _read_kind(
    cls: type[Beacon] | type[RoundFrame],
    data: Bytes,
    starts: IntArray,
    sizes: IntArray,
    head: NDArray[Any],
    ctx: Context,
    limits: Limits,
) -> tuple[BoolArray, FrameTable]:
    """Messages of one kind: which pass, and the table of those that do."""
    layout = cls.LAYOUT
    f = len(starts)
    k = head["k"].astype(np.int64)
    end = HEADER.itemsize + 8 * k  # where the directory ends, within each message
    ok = end <= sizes
    entries, owner = _directory(data, starts, k, ok)
    row_bytes = _ROW_BYTES[layout.kind][entries["id"]]
    rows = entries["rows"].astype(np.int64)
    bad = (row_bytes < 0) | (entries["zero"] != 0) | (rows > limits.max_rows)
    up = np.ones(len(owner), dtype=bool)
    up[1:] = (owner[1:] != owner[:-1]) | (entries["id"][1:] > entries["id"][:-1])
    nbytes = rows * np.maximum(row_bytes, 0)
    padded = (nbytes + 7) & ~np.int64(7)
    first = _run_starts(owner)
    before = np.cumsum(padded) - padded
    within = before - np.repeat(before[first], np.diff(np.append(first, len(owner))))
    offset = starts[owner] + end[owner] + within
    total = end + np.bincount(owner, weights=padded, minlength=f).astype(np.int64)
    ok &= total == sizes
    bad |= ~up
    _mark(ok, owner, bad)
    _mark(ok, owner, ~_zero_padding(data, offset + nbytes, padded - nbytes))
    keep = ok[owner]
    columns = _columns(layout, data, entries["id"][keep], owner[keep], offset[keep], rows[keep],
                       ok)  # fmt: skip
    passed = np.flatnonzero(ok)
    local = np.full(f, -1, dtype=np.int64)
    local[passed] = np.arange(len(passed))
    h = head[passed]
    table = FrameTable(
        layout,
        h["ident"].astype(np.int64),
        h["incarnation"].astype(np.int64),
        h["tick"].astype(np.int64),
        h["round"].astype(np.int64),
        h["degree"].astype(np.int64),
        columns,
    )
    fail = _check(cls, table, ctx)
    if fail.any():
        ok[passed[fail]] = False
        table = table.take(np.flatnonzero(~fail))
    return ok, table


def _directory(
    data: Bytes, starts: IntArray, k: IntArray, ok: BoolArray
) -> tuple[NDArray[Any], IntArray]:
    """Every directory entry of the messages that may hold one, and the message of each."""
    counts = np.where(ok, k, 0)
    owner = np.repeat(np.arange(len(starts), dtype=np.int64), counts)
    first = np.cumsum(counts) - counts
    index = np.arange(len(owner), dtype=np.int64) - np.repeat(first, counts)
    at = starts[owner] + HEADER.itemsize + 8 * index
    raw = data[(at[:, None] + _ENTRY_AT).reshape(-1)]
    return raw.view(ENTRY), owner


def _run_starts(owner: IntArray) -> IntArray:
    if not len(owner):
        return owner
    change = np.ones(len(owner), dtype=bool)
    change[1:] = owner[1:] != owner[:-1]
    return np.flatnonzero(change)


def _mark(ok: BoolArray, owner: IntArray, bad: BoolArray) -> None:
    """The messages owning a bad entry fail."""
    if bad.any():
        ok[owner[bad]] = False


def _zero_padding(data: Bytes, at: IntArray, count: IntArray) -> BoolArray:
    """Whether each run of `count[k]` bytes from at[k] is all zero (a run past the data: no)."""
    good = np.ones(len(at), dtype=bool)
    some = np.flatnonzero(count > 0)
    if not len(some):
        return good
    inside = at[some] + count[some] <= len(data)
    good[some[~inside]] = False
    some = some[inside]
    idx = np.repeat(at[some], count[some]) + _ranks(count[some])
    nonzero = data[idx] != 0
    good[some[np.repeat(np.arange(len(some)), count[some])[nonzero]]] = False
    return good


def _ranks(counts: IntArray) -> IntArray:
    """0..c-1 for each count c, end to end."""
    first = np.cumsum(counts) - counts
    return np.arange(int(counts.sum()), dtype=np.int64) - np.repeat(first, counts)


def _columns(
    layout: Layout,
    data: Bytes,
    block: NDArray[Any],
    owner: IntArray,
    offset: IntArray,
    rows: IntArray,
    ok: BoolArray,
) -> dict[str, Column]:
    """Each block's rows of the accepted messages, end to end, as views where one frame holds
    them all and copies where several do."""
    local = np.cumsum(ok) - 1  # message -> its row in the table
    f = int(ok.sum())
    out = {}
    for b in layout.order:
        mine = np.flatnonzero(block == b.id)
        if not len(mine):
            continue
        counts = np.zeros(f, dtype=np.int64)
        counts[local[owner[mine]]] = rows[mine]
        starts = np.zeros(f + 1, dtype=np.int64)
        np.cumsum(counts, out=starts[1:])
        size = b.row_bytes
        parts = [
            data[o : o + r * size] for o, r in zip(offset[mine].tolist(), rows[mine].tolist(),
                                                   strict=True)
        ]  # fmt: skip
        raw = parts[0] if len(parts) == 1 else np.concatenate(parts)
        values = raw.view(b.np_dtype)
        out[b.name] = Column(values.reshape(-1, b.width) if b.width > 1 else values, starts)
    return out


# -- the checks, column by column ---------------------------------------------------------------


class _Verdict:
    """The frames of a table that failed a rule so far."""

    def __init__(self, table: FrameTable, ctx: Context) -> None:
        self.table, self.ctx = table, ctx
        self.fail = np.zeros(len(table), dtype=bool)

    def frames(self, bad: BoolArray) -> None:
        self.fail |= bad

    def rows(self, name: str, bad: BoolArray) -> None:
        """Rows of column `name` that break a rule: their frames fail."""
        if bad.any():
            col = self.table.column(name)
            self.fail[np.searchsorted(col.starts, np.flatnonzero(bad), side="right") - 1] = True

    def counts(self, *names: str) -> IntArray:
        c = self.table.column(names[0]).counts
        for name in names[1:]:
            self.fail |= self.table.column(name).counts != c
        return c

    def ids(self, name: str, bound: int, *, strict: bool = True) -> None:
        """In [0, bound), and (`strict`) strictly increasing within each frame."""
        col = self.table.column(name)
        v = col.values.astype(np.int64)
        self.rows(name, (v < 0) | (v >= bound))
        if strict and len(v) > 1:
            self.rows(name, _not_up(v, col.starts))

    def least(self, name: str, low: int) -> None:
        self.rows(name, _any_in_row(np.asarray(self.table.column(name).values < low)))

    def finite(self, name: str) -> None:
        self.rows(name, _any_in_row(~np.isfinite(self.table.column(name).values)))

    def in_blocks(self, name: str, sizes: IntArray, sizes_at: IntArray, bound: int) -> None:
        """Column `name` split, frame by frame, into blocks of `sizes` (the frame's blocks at
        sizes_at[f]:sizes_at[f + 1]): each size at least 0 and at most the frame's rows, the
        sizes adding up to them (so no int64 sum can wrap around to them), and the values in
        [0, bound) and strictly increasing within each block."""
        col = self.table.column(name)
        rows = col.counts
        owner = np.repeat(np.arange(len(rows), dtype=np.int64), np.diff(sizes_at))
        wrong = np.zeros(len(rows), dtype=bool)
        wrong[owner[(sizes < 0) | (sizes > rows[owner])]] = True
        total = np.bincount(owner, weights=np.where(wrong[owner], 0, sizes), minlength=len(rows))
        wrong |= total.astype(np.int64) != rows
        self.fail |= wrong
        v = col.values.astype(np.int64)
        self.rows(name, (v < 0) | (v >= bound))
        fine = np.flatnonzero(~wrong & (rows > 1))
        if not len(fine):
            return
        _, blocks = expand(sizes_at[fine], np.diff(sizes_at)[fine])
        _, at = expand(col.starts[fine], rows[fine])
        starts = np.zeros(len(blocks) + 1, dtype=np.int64)
        np.cumsum(sizes[blocks], out=starts[1:])
        bad = _not_up(v[at], starts)
        if bad.any():
            marked = np.zeros(len(v), dtype=bool)
            marked[at[bad]] = True
            self.rows(name, marked)


def _any_in_row(bad: AnyArray) -> BoolArray:
    """Per row of a 1-D or 2-D verdict: whether any of it is set."""
    return np.asarray(bad.any(axis=1) if bad.ndim > 1 else bad, dtype=bool)


def _not_up(v: IntArray, starts: IntArray) -> BoolArray:
    """Rows not above the one before them within their run (`starts`: where runs begin)."""
    bad = np.zeros(len(v), dtype=bool)
    bad[1:] = v[1:] <= v[:-1]
    firsts = starts[:-1][starts[:-1] < len(v)]
    bad[firsts] = False
    return bad


def _check(cls: type[Beacon] | type[RoundFrame], table: FrameTable, ctx: Context) -> BoolArray:
    """Which frames of a parsed table break their kind's rules (`RoundFrame._check`,
    `Beacon._check`, and no NaN or infinity in a float block)."""
    v = _Verdict(table, ctx)
    v.frames((table.sender < 0) | (table.sender >= ctx.n_sensors))
    for b in cls.LAYOUT.order:
        if b.np_dtype == np.float64 and b.name in table.columns:
            v.finite(b.name)
    if cls is Beacon:
        _check_beacon(v)
    else:
        _check_round(v)
    if not table.columns.keys().isdisjoint(user_arrays.BLOCKS):
        _check_users(cls, v)
    return v.fail


def _check_beacon(v: _Verdict) -> None:
    t, ctx = v.table, v.ctx
    v.frames((t.round != 0) | (t.degree != 0))
    v.frames((t.column("q").counts != ctx.dims) | (t.column("p").counts != ctx.dims))
    v.counts("paper.cells", "paper.variances")
    v.ids("paper.cells", ctx.n_cells)
    var = t.column("paper.variances").values
    v.rows("paper.variances", ~(var > 0))


def _check_round(v: _Verdict) -> None:
    t, ctx = v.table, v.ctx
    n, c = ctx.n_sensors, ctx.n_cells
    v.frames((t.round < 1) | (t.round > 1000))
    v.counts("stream.cells", "stream.sigma")
    v.ids("stream.cells", c)
    v.counts("stream.to", "stream.to_link")
    v.ids("stream.to", n)
    link = t.column("stream.to_link").values
    if len(link):
        v.rows("stream.to_link", (link[:, 0] < 0) | (link[:, 1] < -1))
    v.counts("stream.from", "stream.from_link")
    v.ids("stream.from", n)
    v.least("stream.from_link", -1)
    if (
        t.has("stream.base_to")
        or t.has("stream.base_sizes")
        or t.has("stream.base_cells")
        or t.has("stream.base")
    ):
        _check_baselines(v)
    if any(
        t.has(f"stream.{k}") for k in ("closed_to", "closed_link", "closed_cells", "closed_rho")
    ):
        v.counts("stream.closed_to", "stream.closed_link")
        v.ids("stream.closed_to", n, strict=False)
        v.least("stream.closed_link", 0)
        closed = t.column("stream.closed_link")
        sizes = (
            closed.values[:, 1].astype(np.int64) if len(closed.values) else np.zeros(0, np.int64)
        )
        v.in_blocks("stream.closed_cells", sizes, closed.starts, c)
        v.counts("stream.closed_cells", "stream.closed_rho")
    v.counts("stream.reclaimed_to", "stream.reclaimed_epoch")
    v.ids("stream.reclaimed_to", n, strict=False)
    v.least("stream.reclaimed_epoch", 0)
    v.ids("paper.cells", c)
    v.counts("paper.cells", "paper.degree", "paper.state")
    v.ids("ratio.cells", c)
    v.counts("ratio.cells", "ratio.state")


def _check_baselines(v: _Verdict) -> None:
    """`RoundFrame._blocks_of` for the baselines, and each one for a receiver of the frame."""
    t, ctx = v.table, v.ctx
    v.counts("stream.base_to", "stream.base_sizes")
    v.ids("stream.base_to", ctx.n_sensors)
    v.least("stream.base_sizes", 0)
    sizes = t.column("stream.base_sizes")
    v.in_blocks("stream.base_cells", sizes.values.astype(np.int64), sizes.starts, ctx.n_cells)
    v.counts("stream.base_cells", "stream.base")
    base_to, to = t.column("stream.base_to"), t.column("stream.to")
    if len(base_to.values):
        owner = np.repeat(np.arange(len(t), dtype=np.int64), base_to.counts)
        keys = np.repeat(np.arange(len(t), dtype=np.int64), to.counts) * ctx.n_sensors + to.values
        want = owner * ctx.n_sensors + base_to.values.astype(np.int64)
        found = np.isin(want, keys)
        v.rows("stream.base_to", ~found)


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
    `WireMessage.encode` makes of each (empty blocks left out)."""
    layout = table.layout
    f = len(table)
    blocks = [b for b in layout.order if b.name in table.columns]
    counts = np.array([table.column(b.name).counts for b in blocks], dtype=np.int64).reshape(
        len(blocks), f
    ).T  # fmt: skip
    present = counts > 0
    row_bytes = np.array([b.row_bytes for b in blocks], dtype=np.int64)
    nbytes = counts * row_bytes
    padded = (nbytes + 7) & ~np.int64(7)
    k = present.sum(axis=1)
    sizes = HEADER.itemsize + 8 * k + padded.sum(axis=1)
    offsets = np.zeros(f + 1, dtype=np.int64)
    np.cumsum(sizes, out=offsets[1:])
    buf = np.zeros(int(offsets[-1]), dtype=np.uint8)
    head = np.zeros(f, dtype=HEADER)
    head["magic"], head["format"], head["kind"] = MAGIC, FORMAT, layout.kind
    head["version"], head["k"] = layout.version, k
    for field, values in (
        ("ident", table.sender), ("incarnation", table.incarnation), ("tick", table.tick),
        ("round", table.round), ("degree", table.degree),
    ):  # fmt: skip
        _fits(field, values)
        head[field] = values
    buf[(offsets[:-1, None] + _AT).reshape(-1)] = head.view(np.uint8)
    frame, which = np.nonzero(present)
    rank = _ranks(k)
    entry = np.zeros(len(frame), dtype=ENTRY)
    entry["id"] = np.array([b.id for b in blocks], dtype=np.int64)[which] if blocks else 0
    entry["rows"] = counts[frame, which]
    at = offsets[frame] + HEADER.itemsize + 8 * rank
    buf[(at[:, None] + _ENTRY_AT).reshape(-1)] = entry.view(np.uint8)
    data_at = offsets[:-1] + HEADER.itemsize + 8 * k
    before = np.cumsum(padded, axis=1) - padded
    for j, b in enumerate(blocks):
        col = table.column(b.name)
        raw = np.ascontiguousarray(col.values, dtype=b.np_dtype).view(np.uint8).reshape(-1)
        src = col.starts * b.row_bytes
        for g in np.flatnonzero(present[:, j]).tolist():
            d = int(data_at[g] + before[g, j])
            buf[d : d + int(nbytes[g, j])] = raw[src[g] : src[g + 1]]
    return buf.tobytes(), sizes


def _fits(field: str, values: IntArray) -> None:
    bits = 16 if field in ("round", "degree") else 32
    if len(values) and (int(values.min()) < 0 or int(values.max()) >= 1 << bits):
        raise ValueError(f"{field} must fit in {bits} bits")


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
