"""Many frames as columns: one array per block, every frame's rows end to end.

A batch of sensors sends one frame per sensor and hears many; doing the arithmetic once for
all of them needs the frames' blocks side by side, not one small array per frame. A
`FrameTable` holds F frames of one kind (beacons, or round frames) as their header fields,
one entry per frame, and a `Column` per block: the rows of every frame's block laid end to
end, with where each frame's rows start. The reference builds one from its batch's output
and hands it to the receivers as it is; a sensor host builds one from the frames the radio
delivered (`of_frames`) and cuts its own into frames to send (`blocks_of`). The numbers are
the same either way, so the maths that reads a table cannot tell which it got.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from coopsense.protocol.frames import WireMessage
from coopsense.protocol.wire import Layout

AnyArray = NDArray[Any]
IntArray = NDArray[np.int64]


class Column:
    """One block of every frame of a table: `values` (all frames' rows end to end) and
    `starts` (F + 1 of them: frame k's rows are values[starts[k]:starts[k + 1]])."""

    __slots__ = ("_counts", "starts", "values")

    def __init__(self, values: AnyArray, starts: IntArray) -> None:
        self.values, self.starts = values, starts
        self._counts: IntArray | None = None

    @property
    def counts(self) -> IntArray:
        """Rows per frame (worked out once)."""
        if self._counts is None:
            self._counts = np.diff(self.starts)
        return self._counts

    def of(self, k: int) -> AnyArray:
        """Frame k's rows (a view)."""
        return self.values[int(self.starts[k]) : int(self.starts[k + 1])]

    @classmethod
    def empty_of(cls, frames: int, empty: AnyArray) -> Column:
        """A block no frame carries (`empty`: its block's empty array)."""
        return cls(empty, np.zeros(frames + 1, dtype=np.int64))

    @classmethod
    def of_parts(cls, parts: Sequence[AnyArray], empty: AnyArray) -> Column:
        """A column from each frame's rows, in frame order."""
        counts = np.fromiter((len(p) for p in parts), dtype=np.int64, count=len(parts))
        starts = np.zeros(len(parts) + 1, dtype=np.int64)
        np.cumsum(counts, out=starts[1:])
        if not starts[-1]:
            return cls(empty, starts)
        return cls(np.concatenate([p for p in parts if len(p)]), starts)


@dataclass
class FrameTable:
    """F frames of one kind (`layout`): their header fields and their blocks as columns.

    Frame k was sent by `sender[k]` (incarnation `incarnation[k]`) for (`tick[k]`,
    `round[k]`), with radio degree `degree[k]`; a block absent from every frame has no column.
    """

    layout: Layout
    sender: IntArray
    incarnation: IntArray
    tick: IntArray
    round: IntArray
    degree: IntArray
    columns: dict[str, Column] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.sender)

    def column(self, name: str) -> Column:
        """The column of block `name`; an empty one if no frame carries it."""
        found = self.columns.get(name)
        if found is None:
            found = Column.empty_of(len(self), self.layout.by_name[name].empty)
        return found

    def has(self, name: str) -> bool:
        """Whether some frame carries rows of block `name`."""
        found = self.columns.get(name)
        return found is not None and bool(found.starts[-1])

    def take(self, frames: IntArray) -> FrameTable:
        """The table of these frames only (ascending), in that order."""
        columns = {}
        for name, col in self.columns.items():
            counts = col.counts[frames]
            starts = np.zeros(len(frames) + 1, dtype=np.int64)
            np.cumsum(counts, out=starts[1:])
            first = np.repeat(col.starts[frames] - starts[:-1], counts)
            columns[name] = Column(col.values[first + np.arange(int(starts[-1]))], starts)
        return FrameTable(
            self.layout, self.sender[frames], self.incarnation[frames], self.tick[frames],
            self.round[frames], self.degree[frames], columns,
        )  # fmt: skip

    def seq(self) -> IntArray:
        """Each frame's sequence number, tick * 1024 + round (`agents.stream_rows.epoch_of`)."""
        return self.tick * 1024 + self.round

    def blocks_of(self, k: int) -> dict[str, AnyArray]:
        """Frame k's blocks (views), the empty ones left out."""
        out = {}
        for name, col in self.columns.items():
            lo, hi = int(col.starts[k]), int(col.starts[k + 1])
            if hi > lo:
                out[name] = col.values[lo:hi]
        return out

    @classmethod
    def of_frames(cls, frames: Sequence[WireMessage], layout: Layout) -> FrameTable:
        """The table of these frames (each of kind `layout`), in their order."""
        names: dict[str, None] = {}
        for f in frames:
            names |= dict.fromkeys(f.blocks)
        columns = {
            name: Column.of_parts([f.get(name) for f in frames], layout.by_name[name].empty)
            for name in names
        }
        return cls(
            layout,
            _ints([f.ident for f in frames]),
            _ints([f.incarnation for f in frames]),
            _ints([f.tick for f in frames]),
            _ints([f.round for f in frames]),
            _ints([f.degree for f in frames]),
            columns,
        )

    @classmethod
    def of_columns(
        cls,
        layout: Layout,
        sender: IntArray,
        incarnation: IntArray,
        tick: int,
        round_: int,
        degree: IntArray,
        columns: Mapping[str, Column],
    ) -> FrameTable:
        """A batch's own frames of one (tick, round), one per sender, from its columns."""
        f = len(sender)
        return cls(
            layout,
            sender,
            incarnation,
            np.full(f, tick, dtype=np.int64),
            np.full(f, round_, dtype=np.int64),
            degree,
            dict(columns),
        )


def expand(starts: IntArray, counts: IntArray) -> tuple[IntArray, IntArray]:
    """For blocks (start, count): (block index, position) of every element, block by block.

    Positions are start[k], start[k] + 1, ..., start[k] + count[k] - 1 for every k in turn,
    as one repeat of each block's shift plus a count (how the batch kernels index a column's
    rows)."""
    block = np.repeat(np.arange(len(counts)), counts)
    offsets = np.cumsum(counts) - counts
    pos = np.repeat(starts - offsets, counts)
    pos += np.arange(len(pos))
    return block, pos


def concat(tables: Sequence[FrameTable]) -> FrameTable:
    """The frames of `tables` (of one layout) end to end, in order: one table."""
    layout = tables[0].layout
    names = {name: None for t in tables for name in t.columns}
    columns = {}
    for name in names:
        parts = [t.column(name) for t in tables]
        starts = [np.zeros(1, dtype=np.int64)]
        at = 0
        for col in parts:
            starts.append(col.starts[1:] + at)
            at += int(col.starts[-1])
        values = [col.values for col in parts if len(col.values)]
        empty = layout.by_name[name].empty
        columns[name] = Column(np.concatenate(values) if values else empty, np.concatenate(starts))

    def header(name: str) -> IntArray:
        return np.concatenate([getattr(t, name) for t in tables])

    return FrameTable(
        layout,
        header("sender"),
        header("incarnation"),
        header("tick"),
        header("round"),
        header("degree"),
        columns,
    )


class FrameRef(NamedTuple):
    """Frame k of a table: how a receiver holds a frame it heard without copying it out. Its
    header fields come along as plain ints (`refs_in`), so that sorting and splitting a
    sensor's frames reads no array."""

    table: FrameTable
    k: int
    kind: int
    sender: int
    incarnation: int
    tick: int
    round: int


def refs_in(table: FrameTable, rows: Sequence[int]) -> list[FrameRef]:
    """These rows of a table, as references."""
    kind = table.layout.kind
    heads = zip(
        table.sender[rows].tolist(), table.incarnation[rows].tolist(),
        table.tick[rows].tolist(), table.round[rows].tolist(), strict=True,
    )  # fmt: skip
    return [FrameRef(table, k, kind, *head) for k, head in zip(rows, heads, strict=True)]


def refs_of(table: FrameTable) -> list[FrameRef]:
    """Every frame of a table, as a reference."""
    return refs_in(table, list(range(len(table))))


def refs_to(frames: Sequence[WireMessage]) -> list[FrameRef]:
    """Frames given as messages (of any kinds), each as a reference into a table of its kind."""
    by_kind: dict[int, list[int]] = {}
    for k, f in enumerate(frames):
        by_kind.setdefault(f.LAYOUT.kind, []).append(k)
    out: list[FrameRef | None] = [None] * len(frames)
    for ks in by_kind.values():
        table = FrameTable.of_frames([frames[k] for k in ks], frames[ks[0]].LAYOUT)
        for k, ref in zip(ks, refs_of(table), strict=True):
            out[k] = ref
    return [r for r in out if r is not None]


def gathered(refs: Sequence[FrameRef]) -> tuple[FrameTable, IntArray]:
    """One table holding every referenced frame (of one kind), and each reference's row in it:
    the referenced table itself when they all point into one, else their frames end to end."""
    tables: dict[int, FrameTable] = {}
    for r in refs:
        tables.setdefault(id(r.table), r.table)
    if len(tables) == 1:
        return refs[0].table, np.array([r.k for r in refs], dtype=np.int64)
    order = list(tables)
    base = np.cumsum([0] + [len(tables[t]) for t in order])
    where = {t: int(b) for t, b in zip(order, base[:-1].tolist(), strict=True)}
    return concat([tables[t] for t in order]), np.array(
        [where[id(r.table)] + r.k for r in refs], dtype=np.int64
    )


def _ints(values: list[int]) -> IntArray:
    return np.array(values, dtype=np.int64)
