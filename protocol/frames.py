"""The hot path's messages: ticks, controls, beacons and round frames, and the containers they
travel in, a host's `Batch` and the radio's `Delivery`.

Each is a header (`protocol.wire`) and a small directory of named numpy blocks, so a frame
carries only the blocks of the filters that run, and a receiver reads them as views into the
bytes it got, without copies. No pydantic model is built per frame: a message built locally is
trusted as it is, and one that arrives is parsed (`from_bytes`, the structure) and then checked
(`check`, every value against the swarm: ids and cells in range and strictly increasing, sizes
that add up, finite floats) in a few vectorised steps. Both raise `Rejected` with the reason a
message is counted under. The layout of every kind, block by block, is in docs/WIRE.md.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar, Self, TypeVar

import numpy as np
from numpy.typing import NDArray

from coopsense.protocol import user_arrays
from coopsense.protocol.checks import (
    Context,
    Rejected,
    all_finite,
    at_least,
    ids_in,
    increasing_in_blocks,
    sorted_ids_in,
)
from coopsense.protocol.wire import DEFAULT_LIMITS, Block, Layout, Limits, Parsed, encode, parse

AnyArray = NDArray[Any]
W = TypeVar("W", bound="WireMessage")


class WireMessage:
    """A message of the hot path: the header's fields and the blocks present, by name."""

    LAYOUT: ClassVar[Layout]
    __slots__ = ("blocks", "degree", "floats", "ident", "incarnation", "round", "tick")

    def __init__(
        self,
        ident: int,
        tick: int,
        blocks: Mapping[str, AnyArray] | None = None,
        *,
        incarnation: int = 0,
        round_: int = 0,
        degree: int = 0,
    ) -> None:
        self.ident, self.tick, self.incarnation = ident, tick, incarnation
        self.round, self.degree = round_, degree
        self.blocks: dict[str, AnyArray] = dict(blocks or {})
        self.floats: NDArray[np.float64] | None = None  # set by from_bytes: every float block

    def get(self, name: str) -> AnyArray:
        """The block `name`, or an empty (read-only) one if it is absent."""
        found = self.blocks.get(name)
        return self.LAYOUT.by_name[name].empty if found is None else found

    def encode(self) -> bytes:
        return encode(
            self.LAYOUT,
            self.ident,
            self.incarnation,
            self.tick,
            self.round,
            self.degree,
            self.blocks,
        )

    @classmethod
    def from_bytes(cls, data: bytes | memoryview, limits: Limits = DEFAULT_LIMITS) -> Self:
        """Parse (structure only; `check` the values before trusting them)."""
        return cls._of(parse(data, LAYOUTS, (cls.LAYOUT.kind,), limits))

    @classmethod
    def _of(cls, parsed: Parsed) -> Self:
        msg = cls.__new__(cls)
        _, msg.ident, msg.incarnation, msg.tick, msg.round, msg.degree = parsed.header
        msg.blocks, msg.floats = parsed.blocks, parsed.floats
        return msg

    def check(self, ctx: Context) -> None:
        """Raise Rejected unless every value fits the swarm (and the blocks fit together)."""
        floats = self.floats
        if floats is None:  # built here, not parsed: check every float block
            for b in self.LAYOUT.order:
                if b.np_dtype == np.float64 and b.name in self.blocks:
                    _finite(b.name, self.blocks[b.name])
        elif len(floats) and not all_finite(floats):
            raise Rejected("non-finite", "a float block holds a NaN or an infinity")
        self._check(ctx)

    def _check(self, ctx: Context) -> None:
        raise NotImplementedError

    # helpers for `_check`
    def _rows(self, *names: str) -> None:
        """These blocks must have equal numbers of rows."""
        blocks = self.blocks
        first = len(blocks[names[0]]) if names[0] in blocks else 0
        for n in names[1:]:
            if (len(blocks[n]) if n in blocks else 0) != first:
                raise Rejected("invalid", f"{', '.join(names)} must have equal lengths")

    def _cells(self, name: str, ctx: Context) -> None:
        cells = self.blocks.get(name)
        if cells is not None:
            sorted_ids_in(name, cells, ctx.n_cells)

    def _ids(self, name: str, ctx: Context, *, strict: bool = True) -> None:
        ids = self.blocks.get(name)
        if ids is not None:
            if strict:
                sorted_ids_in(name, ids, ctx.n_sensors)
            else:
                ids_in(name, ids, ctx.n_sensors)

    def _position(self, ctx: Context, *names: str) -> None:
        for name in names:
            if len(self.get(name)) != ctx.dims:
                raise Rejected(
                    "out-of-range", f"{name} has {len(self.get(name))} dims, swarm has {ctx.dims}"
                )

    def _no_degree(self) -> None:
        if self.degree:
            raise Rejected("invalid", f"degree {self.degree}: 0 outside round frames")

    def _no_ident(self) -> None:
        """A container (a batch, a delivery) has no id and no degree: both 0."""
        if self.ident:
            raise Rejected("invalid", f"id {self.ident}: 0 in a batch or a delivery")
        self._no_degree()

    def _positive(self, name: str) -> None:
        values = self.blocks.get(name)
        if values is not None and not bool((values > 0).all()):
            raise Rejected("invalid", f"{name} must be positive")

    def __repr__(self) -> str:
        blocks = ", ".join(f"{k}[{len(v)}]" for k, v in self.blocks.items())
        return (
            f"{type(self).__name__}(id={self.ident}, inc={self.incarnation}, tick={self.tick}, "
            f"round={self.round}, degree={self.degree}, {blocks})"
        )


def _finite(name: str, values: AnyArray) -> None:
    if values.size and not all_finite(values):
        raise Rejected("non-finite", f"{name} holds a NaN or an infinity")


def _layout(kind: int, blocks: list[tuple[int, str, str, int]], version: int = 1) -> Layout:
    return Layout(kind, version, [Block(i, name, dtype, width) for i, name, dtype, width in blocks])


class _Moving(WireMessage):
    """A message that carries a sensor's position q and velocity p (blocks 20 and 21)."""

    __slots__ = ()

    @property
    def q(self) -> NDArray[np.float64]:
        return self.get("q")

    @property
    def p(self) -> NDArray[np.float64]:
        return self.get("p")


class TickMsg(_Moving):
    """World -> sensor `ident`: its true state (q, p) at the start of the tick and its readings
    (eqs 3-5): the cells it observes, with value and variance."""

    __slots__ = ()
    LAYOUT = _layout(
        1,
        [
            (1, "cells", "<i4", 1),
            (20, "q", "<f8", 1),
            (21, "p", "<f8", 1),
            (22, "values", "<f8", 1),
            (23, "variances", "<f8", 1),
        ],
    )

    @property
    def sensor(self) -> int:
        return self.ident

    @property
    def cells(self) -> NDArray[np.int32]:
        return self.get("cells")

    @property
    def values(self) -> NDArray[np.float64]:
        return self.get("values")

    @property
    def variances(self) -> NDArray[np.float64]:
        return self.get("variances")

    def _check(self, ctx: Context) -> None:
        ids_in("sensor", self.ident, ctx.n_sensors)
        self._no_degree()
        self._position(ctx, "q", "p")
        self._rows("cells", "values", "variances")
        self._cells("cells", ctx)
        self._positive("variances")


class ControlMsg(WireMessage):
    """Sensor `ident` -> world: the control u_i (eq 40) for the tick, held until the next."""

    __slots__ = ()
    LAYOUT = _layout(2, [(20, "u", "<f8", 1)])

    @property
    def sender(self) -> int:
        return self.ident

    @property
    def u(self) -> NDArray[np.float64]:
        return self.get("u")

    def _check(self, ctx: Context) -> None:
        ids_in("sender", self.ident, ctx.n_sensors)
        self._no_degree()
        self._position(ctx, "u")


class Beacon(_Moving):
    """Round 0 of a tick: who I am and where (q, p); with the paper's filters, also the cells I
    observe and how well (eq 5), which their consensus graphs and weights need; user.*: what
    the user filters put in the beacon (their BEACON arrays, protocol.user_arrays)."""

    __slots__ = ()
    LAYOUT = _layout(
        3,
        [
            (1, "paper.cells", "<i4", 1),
            (14, "user.sections", "<i4", 3),
            (15, "user.cells", "<i4", 1),
            (16, "user.arrays", "<i4", 4),
            (17, "user.names", "|u1", 1),
            (18, "user.ints", "<i8", 1),
            (20, "q", "<f8", 1),
            (21, "p", "<f8", 1),
            (22, "paper.variances", "<f8", 1),
            (70, "user.values", "<f8", 1),
        ],
        version=3,  # 2: the user filters' section; 3: its free arrays (protocol.user_arrays)
    )

    @property
    def sender(self) -> int:
        return self.ident

    def _check(self, ctx: Context) -> None:
        ids_in("sender", self.ident, ctx.n_sensors)
        if self.round != 0:
            raise Rejected("invalid", "a beacon is round 0")
        self._no_degree()
        self._position(ctx, "q", "p")
        self._rows("paper.cells", "paper.variances")
        self._cells("paper.cells", ctx)
        self._positive("paper.variances")
        if not self.blocks.keys().isdisjoint(user_arrays.BLOCKS):
            user_arrays.check(self.blocks, _USER_EMPTY, ctx)


class RoundFrame(WireMessage):
    """Round l >= 1 of a tick: the blocks of every filter that runs (see docs/WIRE.md).

    stream.*: the streaming filter (agents.streaming): its running sums on the cells that
    changed since what its receivers hold, the receivers with each link's epoch and base, what
    it took from each sender, the baselines of cells its receivers may not hold yet, and the
    close handshake of dead links. paper.*: the paper filters' state on the cells it observes,
    with their per-cell degrees. ratio.*: the per-tick ratio filter's mass on the cells it
    holds. user.*: the user filters' named arrays (protocol.user_arrays).
    """

    __slots__ = ()
    LAYOUT = _layout(
        4,
        [
            (1, "stream.cells", "<i4", 1),
            (2, "stream.to", "<i4", 1),
            (3, "stream.to_link", "<i8", 2),  # (epoch, base)
            (4, "stream.from", "<i4", 1),
            (5, "stream.from_link", "<i8", 3),  # (seen, epoch, synced)
            (6, "stream.base_to", "<i4", 1),
            (7, "stream.base_sizes", "<i4", 1),
            (8, "stream.base_cells", "<i4", 1),
            (9, "stream.closed_to", "<i4", 1),
            (10, "stream.closed_link", "<i8", 2),  # (epoch, cells)
            (11, "stream.closed_cells", "<i4", 1),
            (12, "stream.reclaimed_to", "<i4", 1),
            (13, "stream.reclaimed_epoch", "<i8", 1),
            (14, "user.sections", "<i4", 3),  # (slot, cells, arrays)
            (15, "user.cells", "<i4", 1),
            (16, "user.arrays", "<i4", 4),  # (name bytes, columns, rows, kind)
            (17, "user.names", "|u1", 1),
            (18, "user.ints", "<i8", 1),
            (19, "stream.upto", "<i8", 1),  # a cut frame's last key (DESIGN.md §3.7)
            (20, "paper.cells", "<i4", 1),
            (21, "ratio.cells", "<i4", 1),
            (40, "stream.sigma", "<f8", 2),
            (41, "stream.base", "<f8", 2),
            (42, "stream.closed_rho", "<f8", 2),
            (50, "paper.degree", "<f8", 1),
            (51, "paper.state", "<f8", 4),
            (60, "ratio.state", "<f8", 2),
            (70, "user.values", "<f8", 1),
        ],
        # 2: the user filters' section; 3: its free arrays (protocol.user_arrays); 4: stream.upto
        version=4,
    )

    @property
    def sender(self) -> int:
        return self.ident

    def _upto(self) -> None:
        """A cut frame's last key (DESIGN.md §3.7): at most one, >= 0."""
        upto = self.blocks.get("stream.upto")
        if upto is not None and (len(upto) > 1 or (upto < 0).any()):
            raise Rejected("invalid", "stream.upto: at most one key, >= 0")

    def _check(self, ctx: Context) -> None:
        ids_in("sender", self.ident, ctx.n_sensors)
        if not 1 <= self.round <= 1000:
            raise Rejected("invalid", "a round frame's round is 1 to 1000")
        blocks = self.blocks
        if "stream.cells" in blocks or "stream.sigma" in blocks:
            self._rows("stream.cells", "stream.sigma")
            self._cells("stream.cells", ctx)
        if "stream.to" in blocks or "stream.to_link" in blocks:
            self._rows("stream.to", "stream.to_link")
            self._ids("stream.to", ctx)
            links = self.get("stream.to_link").tolist()
            if any(epoch < 0 or base < -1 for epoch, base in links):
                raise Rejected("invalid", "stream.to_link: epochs >= 0, bases >= -1")
        self._upto()
        if "stream.from" in blocks or "stream.from_link" in blocks:
            self._rows("stream.from", "stream.from_link")
            self._ids("stream.from", ctx)
            at_least("stream.from_link", self.get("stream.from_link"), -1)
        if not blocks.keys().isdisjoint(_BASE_BLOCKS):
            self._blocks_of("stream.base_to", "stream.base_sizes", "stream.base_cells", ctx)
            self._rows("stream.base_cells", "stream.base")
            if not set(self.get("stream.base_to").tolist()) <= set(self.get("stream.to").tolist()):
                raise Rejected("invalid", "a baseline is attached only for a receiver")
        if not blocks.keys().isdisjoint(_CLOSED_BLOCKS):
            self._rows("stream.closed_to", "stream.closed_link")
            self._ids("stream.closed_to", ctx, strict=False)
            link = self.get("stream.closed_link")
            at_least("stream.closed_link", link, 0)
            self._sizes_add_up("stream.closed_link", link[:, 1], "stream.closed_cells")
            cells = self.get("stream.closed_cells")
            ids_in("stream.closed_cells", cells, ctx.n_cells)
            increasing_in_blocks("stream.closed_cells", cells, link[:, 1])
            self._rows("stream.closed_cells", "stream.closed_rho")
        if "stream.reclaimed_to" in blocks or "stream.reclaimed_epoch" in blocks:
            self._rows("stream.reclaimed_to", "stream.reclaimed_epoch")
            self._ids("stream.reclaimed_to", ctx, strict=False)
            at_least("stream.reclaimed_epoch", self.get("stream.reclaimed_epoch"), 0)
        if "paper.cells" in blocks or "paper.degree" in blocks or "paper.state" in blocks:
            self._cells("paper.cells", ctx)
            self._rows("paper.cells", "paper.degree", "paper.state")
        if "ratio.cells" in blocks or "ratio.state" in blocks:
            self._cells("ratio.cells", ctx)
            self._rows("ratio.cells", "ratio.state")
        if not blocks.keys().isdisjoint(user_arrays.BLOCKS):
            user_arrays.check(blocks, _USER_EMPTY, ctx)

    def _blocks_of(self, ids: str, sizes: str, cells: str, ctx: Context) -> None:
        """`ids` (strictly increasing sensors) each own a block of `sizes[k]` of `cells`."""
        self._rows(ids, sizes)
        self._ids(ids, ctx)
        counts = self.get(sizes)
        at_least(sizes, counts, 0)
        self._sizes_add_up(sizes, counts, cells)
        values = self.get(cells)
        ids_in(cells, values, ctx.n_cells)
        increasing_in_blocks(cells, values, counts)

    def _sizes_add_up(self, name: str, sizes: AnyArray, cells: str) -> None:
        """`sizes` (each >= 0, the caller's check) add up to the rows of `cells`, exactly: in
        Python ints, or in numpy once each is known to be at most that many (an int64 sum of
        larger ones could wrap around to it)."""
        total = len(self.get(cells))
        if len(sizes) <= 64:
            bad = sum(sizes.tolist()) != total
        else:
            bad = int(sizes.max()) > total or int(sizes.sum()) != total
        if bad:
            raise Rejected("invalid", f"{name} must split {cells} into blocks")


_BASE_BLOCKS = frozenset(
    ("stream.base_to", "stream.base_sizes", "stream.base_cells", "stream.base")
)
# the same dtypes and widths in a beacon and a round frame
_USER_EMPTY = {b: RoundFrame.LAYOUT.by_name[b].empty for b in user_arrays.BLOCKS}
_CLOSED_BLOCKS = frozenset(
    ("stream.closed_to", "stream.closed_link", "stream.closed_cells", "stream.closed_rho")
)


class Batch(WireMessage):
    """Messages of one host, end to end: its sensors' ticks (world -> host), controls or frames
    (host -> world, radio). `ids[k]` is the sensor that message k is for or from (sorted), and
    `sizes[k]` its length; each message is checked on its own when it is taken."""

    __slots__ = ()
    LAYOUT = _layout(6, [(1, "ids", "<i4", 1), (2, "sizes", "<i4", 1), (3, "data", "|u1", 1)])

    def _check(self, ctx: Context) -> None:
        self._no_ident()
        self._rows("ids", "sizes")
        ids = self.get("ids")
        ids_in("ids", ids, ctx.n_sensors)
        if len(ids) > 1 and not bool((ids[1:] >= ids[:-1]).all()):
            raise Rejected("invalid", "ids must be sorted")
        _sizes(self.get("sizes"), len(self.get("data")))

    def messages(self) -> list[tuple[int, memoryview]]:
        """(sensor, message bytes) of every message, as views into the batch."""
        return _cut(self.get("ids").tolist(), self.get("sizes").tolist(), self.get("data"))


class Delivery(WireMessage):
    """Radio -> a host, for one (tick, round): the frames its sensors hear, each once
    (`senders`, `sizes`, `frames`, by sender), and for each of its receivers (`receivers`,
    every live one, with or without frames) the `counts[r]` frames it gets, as positions
    among them (`picks`, in sender order)."""

    __slots__ = ()
    LAYOUT = _layout(
        7,
        [
            (1, "senders", "<i4", 1),
            (2, "sizes", "<i4", 1),
            (3, "frames", "|u1", 1),
            (4, "receivers", "<i4", 1),
            (5, "counts", "<i4", 1),
            (6, "picks", "<i4", 1),
        ],
    )

    def _check(self, ctx: Context) -> None:
        self._no_ident()
        self._rows("senders", "sizes")
        self._ids("senders", ctx)
        _sizes(self.get("sizes"), len(self.get("frames")))
        self._rows("receivers", "counts")
        self._ids("receivers", ctx)
        counts, picks = self.get("counts"), self.get("picks")
        at_least("counts", counts, 0)
        if int(counts.sum()) != len(picks):
            raise Rejected("invalid", "counts must split picks into blocks")
        if len(picks) and (int(picks.min()) < 0 or int(picks.max()) >= len(self.get("senders"))):
            raise Rejected("out-of-range", "picks outside the frames")
        increasing_in_blocks("picks", picks, counts)

    def bundles(self) -> list[tuple[int, list[tuple[int, memoryview]]]]:
        """(receiver, [(sender, frame bytes)]) for every receiver, the frames as views."""
        senders = self.get("senders").tolist()
        frames = _cut(senders, self.get("sizes").tolist(), self.get("frames"))
        picks, out, at = self.get("picks").tolist(), [], 0
        for receiver, count in zip(
            self.get("receivers").tolist(), self.get("counts").tolist(), strict=True
        ):
            out.append((receiver, [frames[k] for k in picks[at : at + count]]))
            at += count
        return out


def _sizes(sizes: AnyArray, total: int) -> None:
    if len(sizes) and (int(sizes.min()) < 24 or bool((sizes % 8).any())):
        raise Rejected("invalid", "a message inside is a multiple of 8 bytes, 24 at least")
    if int(sizes.sum()) != total:
        raise Rejected("invalid", "sizes must add up to the bytes carried")


def _cut(ids: list[int], sizes: list[int], data: AnyArray) -> list[tuple[int, memoryview]]:
    raw, out, at = data.data, [], 0
    for ident, size in zip(ids, sizes, strict=True):
        out.append((ident, raw[at : at + size]))
        at += size
    return out


def batch(messages: list[tuple[int, bytes]]) -> bytes:
    """The bytes of a Batch of (sensor, message bytes), sorted by sensor (stable)."""
    messages = sorted(messages, key=lambda m: m[0])
    blocks = {
        "ids": np.array([i for i, _ in messages], dtype="<i4"),
        "sizes": np.array([len(raw) for _, raw in messages], dtype="<i4"),
        "data": np.frombuffer(b"".join(raw for _, raw in messages), dtype=np.uint8),
    }
    return encode(Batch.LAYOUT, 0, 0, 0, 0, 0, blocks)


DELIVERY_BUDGET = 4 * 1024 * 1024
"""Frame bytes per Delivery, at most (unless one receiver's frames alone weigh more): a host
gets a slot's frames in as many Deliveries as it takes, well under the 16 MiB a message may
have (`protocol.wire.Limits.max_bytes`)."""


def deliveries(
    tick: int,
    round_: int,
    heard: dict[int, list[tuple[int, bytes]]],
    budget: int = DELIVERY_BUDGET,
) -> list[bytes]:
    """The Deliveries of a slot to one host: `heard` is receiver -> its (sender, frame bytes).
    Receivers go in id order, as many to a Delivery as fit in `budget` bytes of frames (each
    frame once per Delivery, whatever number of its receivers hear it)."""
    out: list[bytes] = []
    frames: dict[int, bytes] = {}
    to: dict[int, list[int]] = {}
    for receiver in sorted(heard):
        got = heard[receiver]
        new = {s: raw for s, raw in got if s not in frames}
        if to and sum(map(len, frames.values())) + sum(map(len, new.values())) > budget:
            out.append(delivery(tick, round_, frames, to))
            frames, to, new = {}, {}, dict(got)
        frames.update(new)
        to[receiver] = [s for s, _ in got]
    if to:
        out.append(delivery(tick, round_, frames, to))
    return out


def delivery(tick: int, round_: int, frames: dict[int, bytes], to: dict[int, list[int]]) -> bytes:
    """The bytes of a Delivery: `frames` by sender, and for each receiver of `to` (every live
    one of the host) the senders whose frames it gets. The frames' bytes go as they came:
    nothing is decoded or encoded again."""
    senders = sorted(frames)
    at = {s: k for k, s in enumerate(senders)}
    receivers = sorted(to)
    picks = [at[s] for r in receivers for s in sorted(to[r])]
    blocks = {
        "senders": np.array(senders, dtype="<i4"),
        "sizes": np.array([len(frames[s]) for s in senders], dtype="<i4"),
        "frames": np.frombuffer(b"".join(frames[s] for s in senders), dtype=np.uint8),
        "receivers": np.array(receivers, dtype="<i4"),
        "counts": np.array([len(to[r]) for r in receivers], dtype="<i4"),
        "picks": np.array(picks, dtype="<i4"),
    }
    return encode(Delivery.LAYOUT, 0, 0, tick, round_, 0, blocks)


HOT_KINDS: tuple[type[WireMessage], ...] = (
    TickMsg,
    ControlMsg,
    Beacon,
    RoundFrame,
    Batch,
    Delivery,
)
LAYOUTS: dict[int, Layout] = {cls.LAYOUT.kind: cls.LAYOUT for cls in HOT_KINDS}
_BY_KIND: dict[int, type[WireMessage]] = {cls.LAYOUT.kind: cls for cls in HOT_KINDS}
_KINDS: dict[tuple[type[WireMessage], ...], tuple[int, ...]] = {}


def read_frame(
    data: bytes | memoryview, ctx: Context, limits: Limits = DEFAULT_LIMITS
) -> Beacon | RoundFrame:
    """Parse and check a beacon or a round frame (`read`)."""
    msg = read(data, (Beacon, RoundFrame), ctx, limits)
    assert isinstance(msg, (Beacon, RoundFrame))
    return msg


def read(
    data: bytes | memoryview,
    expect: tuple[type[W], ...],
    ctx: Context,
    limits: Limits = DEFAULT_LIMITS,
) -> W:
    """Parse and check a message of one of the `expect`ed kinds; raise Rejected otherwise."""
    kinds = _KINDS.get(expect)
    if kinds is None:
        kinds = _KINDS[expect] = tuple(c.LAYOUT.kind for c in expect)
    parsed = parse(data, LAYOUTS, kinds, limits)
    msg = _BY_KIND[parsed.header.kind]._of(parsed)
    msg.check(ctx)
    assert isinstance(msg, expect)
    return msg
