"""Streaming ratio consensus with running sums, for a batch of sensors held as rows, sans-IO.

Each sensor holds, per cell, a value mass y and an information mass z; a measurement m with
variance V adds (m / V, 1 / V). Every round a sensor splits the mass of the cells it pushes
(`agents.push`) into 1 + |D| equal shares (D: the sensors it sends to), keeps one, and adds one
share to its running sum sigma; its frame carries sigma. A receiver credits sigma - rho, rho
being the sigma it last credited on that link, so a lost frame loses nothing: the next one
carries the difference (Hadjicostis, Dominguez-Garcia, Vaidya, IEEE TAC 2016). y / z then
tracks the inverse-variance mean of every measurement the sensor's part of the swarm has made:
the centralized estimate (DESIGN.md §3.4).

`StreamRows` is that filter for R sensors at once, one row each: the reference simulation
holds the whole swarm as one batch, a sensor host its own sensors. A row changes only through
what its own sensor did (`inject`, `send`) and what the radio delivered to it (`receive`:
frames as columns, `protocol.frame_table`, with the (row, frame) pairs delivered); no row ever
reads another's state, so a row computes the same numbers whichever batch it is in, and a
lockstep mission equals the reference to the last bit by construction. The batch is only a
way to do every row's arithmetic in a few numpy calls instead of many per sensor.

Frames carry only what changed (DESIGN.md §3.7). A cell's key is seq * (C + 1) + cell, from
the seq of its last push; each receiver says, per link, the key up to which its rho equals
the sender's sigma (it is *synced* there); a frame carries every cell whose key is above the
least synced key among its receivers (a new link: synced just before its birth) and names
each receiver's base. So every whole frame that arrives brings its receiver level with the
sender on every cell, as a whole map would. Under a budget (`frame_bytes`) a frame carries
the oldest of those changes that fit (`stream_budget`) and names the key of its last
(`stream.upto`): its receivers are synced up to there, and a cell waits (is not pushed again)
while its last push is not in a frame yet or a receiver may lack its baseline.

Links come and go (DESIGN.md §3.5). A link j -> i is born when i joins D_j: its epoch is the
sequence number of its first frame, its baseline j's sigma just before it. j attaches the
baseline of a cell first changed after the birth to the frames that carry it until i is synced
past the frame that first carried it (`fresh`: per link and cell, that frame). A frame names
its receivers, so i credits nothing once it is no longer one. When i leaves D_j, j keeps the
link's final sigma and the number of its first frame that no longer names i; the first such
frame i takes closes the link at i, which then reports its final rho until j acknowledges, and
j takes back sigma_final - rho (or sigma_final - baseline once i has taken frames past the
close without reporting: it never held the link). What stays stranded is what was on a link
whose ends never hear each other again.

A sensor keeps, per other sensor, the net mass their finished links brought it (credited less
sent, plus what it took back: `settled`); with its live links' it is all that ever passed
between the two. When a neighbour is gone (its token went, or a newer incarnation of it is
heard) each survivor undoes it (`undo`): takes back all it sent it and gives back all it
credited from it, so that nothing of that sensor's links is left anywhere and the survivors
hold their own readings and each other's (flow updating: Jesus, Baquero, Almeida 2009/2015).
A crash then takes only the crashed sensor's own readings; its next incarnation starts from
its checkpoint's own readings (`own`: `restore`, counted as put in anew), and a sensor whose
neighbours may have undone it without its knowing (a pause) starts again from all of its own
(`reborn`). An undo can leave a row's z on a cell below zero for a while; there it shows the
estimate it last pushed, and pushes nothing (DESIGN.md §3.5, §7.2).

Credits go in one order, the one every row adds in: per cell, ((0 + d_1) + d_2) + ... over
its senders in id order, then mass + that. Rows of the (y, z) arrays are read and written as
16-byte items through complex128 views, at the speed of 1-D indexing; the only complex
arithmetic on them is addition, which is the two float additions of y and z.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.push import refresh_phase, round_counter
from coopsense.agents.stream_budget import acks_per_frame, blocks_bytes, frame_bytes, room
from coopsense.agents.stream_kernels import (
    carried,
    carried_within,
    credit,
    find_in,
    fresh_baselines,
    push,
    take_baselines,
)
from coopsense.protocol.frame_table import Column, FrameTable
from coopsense.protocol.scenario import Scenario

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
Items = NDArray[np.complex128]  # (y, z) pairs as 16-byte items: a container, never arithmetic

NEVER = -(2**62)  # a sequence number before every frame
# per row; cut: frames cut to the budget, over_budget: over it, by what cannot be cut;
# undone: neighbours undone (`StreamRows.undo`) with something between them
COUNTS = (
    "stale", "links_born", "links_died", "pushed", "carried", "cut", "over_budget", "undone"
)  # fmt: skip
DUST = 1e-13  # |z| below this share of a row's largest, after an undo: rounding, dropped
CARRIED_ALL = 2**62  # a key after every cell's: no change waits for a frame
ACK_TICKS = 5  # ticks a sensor keeps saying what it took from a sender, or that it took back
_NONE = np.zeros(0, dtype=np.int64)
# the close handshake's blocks (`stream.<name>`): dead in-links' reports, and acknowledgements
_HANDSHAKE = (
    "closed_to", "closed_link", "closed_cells", "closed_rho", "reclaimed_to", "reclaimed_epoch"
)  # fmt: skip


def min_z(scenario: Scenario) -> float:
    """The least information (z) a cell's estimate is taken from: a millionth of one reading's
    least (1 / V at the sensing range, eq 5) spread over the swarm. Less is what undos leave
    to cancel out between sensors (its y / z means nothing), or too little to matter."""
    s = scenario.sensors
    least = s.sensing_range**2 / (s.sensing_range**2 + s.c_v)
    return 1e-6 * least / s.count


def epoch_of(tick: int, round_: int) -> int:
    """A (tick, round) as one sortable number: a link's epoch, a frame's sequence number."""
    return tick * 1024 + round_


def whole_key(seq: IntArray | int, n_cells: int) -> Any:
    """The sync key of a whole frame of sequence number `seq`: above the key
    (seq * (C + 1) + cell) of every cell last changed at or before it (DESIGN.md §3.7)."""
    return seq * (n_cells + 1) + n_cells


def items(a: FloatArray) -> Items:
    """A C-contiguous (..., 2) float64 array as a flat array of (y, z) items (a view)."""
    return a.view(np.complex128).reshape(-1, copy=False)


def pairs(it: Items) -> FloatArray:
    """(y, z) items as a (k, 2) float64 array (a view)."""
    return it.view(np.float64).reshape(-1, 2)


def starts_of(group: IntArray, groups: int) -> IntArray:
    """Where each of `groups` groups starts in a sorted array of group numbers (groups + 1)."""
    return np.searchsorted(group, np.arange(groups + 1)).astype(np.int64)


@dataclass
class _Closing:
    """A dead link row -> i, at the row, until its uncredited rest is taken back."""

    sigma: FloatArray  # the row's sigma in the last frame that named i
    baseline: FloatArray
    closed_seq: int  # seq of the row's first frame that did not name i


@dataclass
class _Report:
    """A dead link j -> row: its final rho on the cells the row knew, reported until j takes
    it back, and what the row credited on it (z)."""

    cells: IntArray
    rho: FloatArray
    credited: float


@dataclass
class _RowLinks:
    """What one row keeps of links that died or were forgotten: few, so kept in Python."""

    closing: dict[int, dict[int, _Closing]] = field(default_factory=dict)  # by (i, epoch)
    closed: dict[tuple[int, int], _Report] = field(default_factory=dict)  # by (j, epoch)
    reclaim_acks: dict[tuple[int, int], int] = field(default_factory=dict)  # -> tick said
    # per other end: the net (y, z) mass per cell its finished links brought (DESIGN.md §3.5)
    settled: dict[int, FloatArray] = field(default_factory=dict)
    # per other end: the epoch of the first link with it since it was last undone
    first: dict[int, int] = field(default_factory=dict)


class _Pool:
    """Per-link arrays, one slot per live link for its whole life (links coming and going move
    no rows): int64 fields, and per-cell arrays of `cell_shapes` (name -> (trailing, dtype))."""

    def __init__(self, n_cells: int, cell_shapes: dict[str, tuple[tuple[int, ...], Any]]) -> None:
        self.c = n_cells
        self.shapes = cell_shapes
        self.row = np.zeros(0, dtype=np.int64)  # the batch row it belongs to
        self.other = np.zeros(0, dtype=np.int64)  # the sensor at the link's other end
        self.epoch = np.zeros(0, dtype=np.int64)
        self.synced = np.zeros(0, dtype=np.int64)
        self.cells: dict[str, NDArray[Any]] = {
            name: np.zeros((0, n_cells, *tail), dtype=dt)
            for name, (tail, dt) in cell_shapes.items()
        }
        self.free: list[int] = []
        self.live = np.zeros(0, dtype=bool)
        self._grow(8)  # slot 0 exists: a gather through a masked-out slot reads something

    def alloc(self, k: int) -> IntArray:
        """k free slots (their contents undefined)."""
        if len(self.free) < k:
            self._grow(k - len(self.free))
        got, self.free = self.free[:k], self.free[k:]
        slots = np.array(got, dtype=np.int64)
        self.live[slots] = True
        return slots

    def release(self, slots: IntArray) -> None:
        self.free += slots.tolist()
        self.live[slots] = False

    def _grow(self, more: int) -> None:
        old = len(self.row)
        new = old + more + (old + more) // 2
        for name in ("row", "other", "epoch", "synced"):
            a = getattr(self, name)
            setattr(self, name, np.concatenate([a, np.zeros(new - old, dtype=np.int64)]))
        self.live = np.concatenate([self.live, np.zeros(new - old, dtype=bool)])
        for name, a in self.cells.items():
            grown = np.zeros((new, *a.shape[1:]), dtype=a.dtype)
            grown[:old] = a
            self.cells[name] = grown
        self.free += list(range(old, new))


def find_id(col: Column, frame: IntArray, ident: IntArray) -> tuple[IntArray, BoolArray]:
    """Where id `ident[k]` is in frame `frame[k]`'s rows of the sorted-id column `col`, and
    whether it is there at all."""
    if not len(col.values) or not len(frame):
        return np.zeros(len(frame), dtype=np.int64), np.zeros(len(frame), dtype=bool)
    return find_in(np.asarray(col.values, dtype=np.int64), col.starts, frame, ident)


class StreamRows:
    """The running-sums filter of R sensors (`ids[row]` is row's sensor; `n_sensors` in the
    swarm; `rounds` per tick; `tolerance` and `refresh` the push rule's, `agents.push`)."""

    def __init__(
        self,
        n_sensors: int,
        n_cells: int,
        ids: IntArray,
        rounds: int = 5,
        tolerance: float = 0.0,
        refresh: int = 50,
        frame_bytes: int | None = None,
        min_z: float = 0.0,
    ) -> None:
        self.n, self.c = n_sensors, n_cells
        self.min_z = min_z  # the least z a cell's estimate y / z is taken at (`estimate`)
        self.frame_bytes = frame_bytes  # the budget of a frame's stream part; None: none
        self.ids = np.asarray(ids, dtype=np.int64)
        r = len(self.ids)
        self.rounds, self.tolerance, self.refresh = rounds, tolerance, refresh
        self.phase = refresh_phase(self.ids, n_cells, refresh)
        self.mass = np.zeros((r, n_cells, 2))
        self.own = np.zeros((r, n_cells, 2))  # its own readings (and those restored): no one's else
        self.sigma = np.zeros((r, n_cells, 2))
        self.changed = np.full((r, n_cells), NEVER, dtype=np.int64)  # seq of the last push
        self.last_pushed = np.full((r, n_cells), np.nan)  # the estimate at the last push
        self.seen = np.full((r, n_sensors), -1, dtype=np.int64)  # per sender: newest seq
        self.seen_tick = np.full((r, n_sensors), NEVER, dtype=np.int64)  # ... the tick it came
        self.since = np.full(r, NEVER, dtype=np.int64)  # links into a row born before: not its
        # the live links: per row and other end, its slot (-1: none)
        self.out_slot = np.full((r, n_sensors), -1, dtype=np.int64)
        self.in_slot = np.full((r, n_sensors), -1, dtype=np.int64)
        self.outs = _Pool(n_cells, {"baseline": ((2,), np.float64), "fresh": ((), np.int64)})
        self.outs_fresh_any = np.zeros(len(self.outs.row), dtype=bool)  # baselines to attach?
        self.ins = _Pool(
            n_cells,
            {"rho": ((2,), np.float64), "known": ((), np.bool_), "start": ((2,), np.float64)},
        )
        self.dead = [_RowLinks() for _ in range(r)]
        self.closing_to = np.zeros((r, n_sensors), dtype=bool)  # a dead link to i awaits
        self.newest_out = np.full(r, NEVER, dtype=np.int64)  # epoch of a row's newest out-link
        self.handshaking = np.zeros(r, dtype=bool)  # a row reports dead links or acks
        # the books, as (y, z) totals: injected = held + sent - credited over the whole swarm
        self.injected = np.zeros((r, 2))
        self.sent = np.zeros((r, 2))
        self.credited = np.zeros((r, 2))  # reclaimed included
        self.reclaimed = np.zeros((r, 2))
        self.restored = np.zeros((r, 2))  # from a checkpoint
        self.dust = np.zeros((r, 2))  # rounding dropped after undos (`DUST`)
        self.counts = {k: np.zeros(r, dtype=np.int64) for k in COUNTS}
        self.largest = np.zeros(r, dtype=np.int64)  # bytes of the largest frame (stream part)
        self.bytes_out = np.zeros(r, dtype=np.int64)  # ... and of all of them
        # the key up to which a row's last frame carried its changes (DESIGN.md §3.7)
        self.carried_upto = np.full(r, CARRIED_ALL, dtype=np.int64)

        self._total = np.zeros((r, n_cells, 2))  # each round's credit sums, 0 between rounds

    @classmethod
    def of(cls, scenario: Scenario, ids: IntArray) -> StreamRows:
        cons = scenario.consensus
        return cls(
            scenario.sensors.count,
            scenario.grid.n_cells,
            ids,
            cons.iterations,
            cons.push_tolerance,
            cons.push_refresh,
            cons.frame_bytes,
            min_z(scenario),
        )

    def __len__(self) -> int:
        return len(self.ids)

    def _sel(self, rows: IntArray) -> IntArray | slice:
        """`rows` (ascending, distinct) as an index: every row is a slice, so that the state is
        read as views, not copied."""
        return slice(None) if len(rows) == len(self.ids) else rows

    # -- a row's life ----------------------------------------------------------------------

    def reset(self, row: int) -> None:
        """Row `row` starts afresh, as a new sensor would: nothing held, no link (a crashed
        sensor's all goes with it)."""
        self.mass[row] = 0.0
        self.own[row] = 0.0
        self._unlink(row)
        self.last_pushed[row] = np.nan
        for books in (self.injected, self.sent, self.credited, self.reclaimed, self.restored):
            books[row] = 0.0
        self.dust[row] = 0.0
        for count in self.counts.values():
            count[row] = 0
        self.largest[row] = 0
        self.bytes_out[row] = 0

    def reborn(self, row: int) -> None:
        """Row `row` starts again from all of its own readings, with no link, as a new
        incarnation (one its neighbours may have undone: a pause). Nothing is lost: the mass
        of others it held is theirs again once they undo it (`undo`)."""
        self.mass[row] = self.own[row]
        self._unlink(row)

    def _unlink(self, row: int) -> None:
        """Row `row` holds no link and has heard no one (its books stay)."""
        self.sigma[row] = 0.0
        self.changed[row] = NEVER
        self.seen[row] = -1
        self.seen_tick[row] = NEVER
        self.since[row] = NEVER
        for pool, slots in ((self.outs, self.out_slot), (self.ins, self.in_slot)):
            mine = slots[row][slots[row] >= 0]
            pool.release(mine)
            slots[row] = -1
        self.dead[row] = _RowLinks()
        self.closing_to[row] = False
        self.newest_out[row] = NEVER
        self.handshaking[row] = False
        self.carried_upto[row] = CARRIED_ALL

    def start(self, row: int, tick: int) -> None:
        """Row `row`'s sensor heard of its first tick, `tick`: a link into it born before was
        not its own but a previous incarnation's."""
        if self.since[row] == NEVER:
            self.since[row] = epoch_of(tick, 0)

    def inject(
        self, row: IntArray, cell: IntArray, value: FloatArray, variance: FloatArray
    ) -> None:
        """Fold readings in: (m / V, 1 / V) on (row[k], cell[k]), no pair twice."""
        flat = row * self.c + cell
        y, z = value / variance, 1.0 / variance
        for held in (self.mass.reshape(-1, 2), self.own.reshape(-1, 2)):
            held[flat, 0] += y
            held[flat, 1] += z
        if len(row):
            at = starts_of(row, len(self.ids))
            has = np.flatnonzero(np.diff(at))
            self.injected[has, 0] += np.add.reduceat(y, at[has])
            self.injected[has, 1] += np.add.reduceat(z, at[has])

    def restore(self, row: int, own: FloatArray) -> None:
        """Start row `row` from a checkpoint's own readings `own` (cells, 2), before its first
        tick: the books count them as put in anew (`restored`)."""
        self.mass[row] = own
        self.own[row] = own
        self.restored[row] += own.sum(axis=0)

    # -- sending ---------------------------------------------------------------------------

    def send(
        self, rows: IntArray, tick: int, round_: int, receivers: BoolArray
    ) -> dict[str, Column]:
        """Every row of `rows` (ascending) pushes over its receivers (`receivers[k, i]`: sensor
        i is in D of rows[k]) and returns its frame's blocks, as columns in `rows`' order."""
        seq = epoch_of(tick, round_)
        self._relink(rows, seq, receivers)
        at, dst = np.nonzero(receivers)  # by row, then receiver
        degree = np.bincount(at, minlength=len(rows))
        slots = self.out_slot[rows[at], dst]  # the links are the receivers now
        by_row = starts_of(at, len(rows))
        bases = self.outs.synced[slots]
        threshold = np.full(len(rows), whole_key(seq, self.c), dtype=np.int64)
        sends = np.flatnonzero(degree)
        if len(sends):
            threshold[sends] = np.minimum.reduceat(bases, by_row[sends])
        self._push(rows, tick, round_, degree, seq, slots, by_row)
        epochs = self.outs.epoch[slots]
        out = {
            "stream.to": Column(dst, by_row),
            "stream.to_link": Column(np.column_stack([epochs, bases]), by_row),
        }
        out |= self._heard_columns(rows, tick, seq)
        out |= self._handshake_columns(rows, tick)
        fixed = blocks_bytes(out, len(rows))  # what a cut cannot take from
        sel = self._sel(rows)
        whole = np.full(len(rows), whole_key(seq, self.c), dtype=np.int64)
        upto, cut_part = whole, {}
        if self.frame_bytes is None:
            cell_starts, cells, sigma = carried(rows, self.changed, threshold, self.sigma)
        else:
            owed = np.bincount(at, weights=self.outs_fresh_any[slots], minlength=len(rows))
            cell_starts, cells, sigma, upto = carried_within(
                rows, self.changed, threshold, self.sigma,
                room(self.frame_bytes, fixed, owed.astype(np.int64)), whole,
                (slots, by_row, self.outs.cells["fresh"], self.outs_fresh_any, self.outs.synced),
            )  # fmt: skip
            cut = np.flatnonzero(upto != whole)
            self.counts["cut"][sel] += upto != whole
            self.carried_upto[sel] = upto
            cut_part["stream.upto"] = Column(upto[cut], starts_of(cut, len(rows)))
        self.counts["carried"][sel] += np.diff(cell_starts)
        cut_part["stream.cells"] = Column(cells, cell_starts)
        cut_part["stream.sigma"] = Column(sigma, cell_starts)
        cut_part |= self._baseline_columns(rows, at, dst, slots, upto)
        size = frame_bytes(cut_part, len(rows)) + fixed
        self.largest[sel] = np.maximum(self.largest[sel], size)
        self.bytes_out[sel] += size
        if self.frame_bytes is not None:  # what cannot be cut may alone be over the budget
            self.counts["over_budget"][sel] += size > self.frame_bytes
        return out | cut_part

    def _relink(self, rows: IntArray, seq: int, receivers: BoolArray) -> None:
        """Close the links to those no longer in D, open links to those new in it."""
        live = self.out_slot[self._sel(rows)] >= 0
        if np.array_equal(live, receivers):
            return
        gone_at, gone = np.nonzero(live & ~receivers)
        for k, i in zip(gone_at.tolist(), gone.tolist(), strict=True):
            row = int(rows[k])
            slot = int(self.out_slot[row, i])
            baseline = self.outs.cells["baseline"][slot].copy()
            closing = _Closing(self.sigma[row].copy(), baseline, seq)
            self.dead[row].closing.setdefault(i, {})[int(self.outs.epoch[slot])] = closing
            self._settle(row, i, closing.baseline - closing.sigma)  # all it sent, until reclaimed
            self.closing_to[row, i] = True
            self.out_slot[row, i] = -1
            self.outs.release(np.array([slot]))
        if len(gone_at):
            np.add.at(self.counts["links_died"], rows[gone_at], 1)
            for row in np.unique(rows[gone_at]).tolist():
                mine = self.out_slot[row][self.out_slot[row] >= 0]
                self.newest_out[row] = self.outs.epoch[mine].max() if len(mine) else NEVER
        born_at, born = np.nonzero(receivers & ~live)
        if not len(born_at):
            return
        slots = self.outs.alloc(len(born_at))
        if len(self.outs_fresh_any) < len(self.outs.row):
            grown = np.zeros(len(self.outs.row), dtype=bool)
            grown[: len(self.outs_fresh_any)] = self.outs_fresh_any
            self.outs_fresh_any = grown
        owner = rows[born_at]
        self.out_slot[owner, born] = slots
        pool = self.outs
        pool.row[slots], pool.other[slots] = owner, born
        pool.epoch[slots], pool.synced[slots] = seq, whole_key(seq - 1, self.c)
        for k, i in zip(owner.tolist(), born.tolist(), strict=True):
            self.dead[k].first.setdefault(i, seq)
        pool.cells["baseline"][slots] = self.sigma[owner]
        pool.cells["fresh"][slots] = NEVER
        self.outs_fresh_any[slots] = False
        self.newest_out[owner] = seq
        np.add.at(self.counts["links_born"], owner, 1)

    def _push(
        self,
        rows: IntArray,
        tick: int,
        round_: int,
        degree: IntArray,
        seq: int,
        slots: IntArray,
        by_row: IntArray,
    ) -> None:
        """Split the mass of the cells the push rule picks over each row's receivers (their
        links' `slots`, row k's at by_row[k]:by_row[k + 1]): one share of mass / (1 + |D|)
        kept, one added to sigma."""
        push(
            rows, degree, round_counter(tick, round_, self.rounds), self.refresh,
            self.tolerance, seq,
            (self.mass, self.sigma, self.last_pushed, self.changed, self.phase, self.newest_out),
            (slots, by_row, self.outs.epoch, self.outs.cells["fresh"], self.outs_fresh_any,
             self.outs.synced),
            (self.counts["pushed"], self.sent),
            None if self.frame_bytes is None else self.carried_upto,
        )  # fmt: skip

    def _heard_columns(self, rows: IntArray, tick: int, seq: int) -> dict[str, Column]:
        """Per sender heard in the last ACK_TICKS ticks (or that a row holds a link from): the
        newest frame taken, and the link from it (epoch, and the key up to which the row is
        synced; -1 for none). Under a budget a frame says at most `acks_per_frame` of them,
        a window that turns with the frame's seq over the senders in id order: each is said
        again in a later frame, and what it says only ever moves on."""
        sel = self._sel(rows)
        inn = self.in_slot[sel]
        who, j = np.nonzero((self.seen_tick[sel] >= tick - ACK_TICKS) | (inn >= 0))
        if self.frame_bytes is not None and len(who):
            who, j = self._ack_window(who, j, len(rows), seq)
        slot = inn[who, j]
        has = slot >= 0
        safe = np.maximum(slot, 0)
        link = np.column_stack(
            [
                self.seen[rows[who], j],
                np.where(has, self.ins.epoch[safe], -1),
                np.where(has, self.ins.synced[safe], -1),
            ]
        )
        at = starts_of(who, len(rows))
        return {"stream.from": Column(j, at), "stream.from_link": Column(link, at)}

    def _ack_window(
        self, who: IntArray, j: IntArray, groups: int, seq: int
    ) -> tuple[IntArray, IntArray]:
        """Of each group's entries (`who` sorted), the `acks_per_frame` from position seq mod
        its count on, cyclically."""
        assert self.frame_bytes is not None
        most = acks_per_frame(self.frame_bytes)
        at = starts_of(who, groups)
        count = np.diff(at)[who]
        pos = np.arange(len(who)) - at[who]
        keep = (pos - seq) % np.maximum(count, 1) < most
        return who[keep], j[keep]

    def _baseline_columns(
        self, rows: IntArray, at: IntArray, dst: IntArray, slots: IntArray, upto: IntArray
    ) -> dict[str, Column]:
        """The baselines of the carried cells (key up to each row's `upto`) a receiver may
        not hold: first changed on its link after the key it is synced at."""
        maybe = np.flatnonzero(self.outs_fresh_any[slots])
        if not len(maybe):
            return {}
        s = slots[maybe]
        pool = self.outs
        pending, sizes, cell, values = fresh_baselines(
            s, rows[at[maybe]], upto[at[maybe]], self.changed, pool.cells["fresh"],
            pool.synced, pool.cells["baseline"],
        )  # fmt: skip
        self.outs_fresh_any[s] = pending > 0
        has = np.flatnonzero(sizes)
        if not len(has):
            return {}
        owner = at[maybe[has]]  # the group row of each receiver with baselines
        by_row = starts_of(owner, len(rows))
        cells_by_row = np.zeros(len(rows) + 1, dtype=np.int64)
        np.add.at(cells_by_row, owner + 1, sizes[has])
        cells_by_row = np.cumsum(cells_by_row)
        return {
            "stream.base_to": Column(dst[maybe[has]], by_row),
            "stream.base_sizes": Column(sizes[has], by_row),
            "stream.base_cells": Column(cell, cells_by_row),
            "stream.base": Column(values, cells_by_row),
        }

    def _handshake_columns(self, rows: IntArray, tick: int) -> dict[str, Column]:
        """Each row's dead in-links' final rho, until taken back, and what it took back, for a
        while (few rows have any: built row by row, for those only)."""
        busy = np.flatnonzero(self.handshaking[rows])
        if not len(busy):
            return {}
        names = _HANDSHAKE
        parts: dict[str, list[NDArray[Any]]] = {k: [] for k in names}
        per_row = {k: np.zeros(len(rows), dtype=np.int64) for k in ("closed", "cells", "acks")}
        for k in busy.tolist():
            row = int(rows[k])
            dead = self.dead[row]
            for key in [key for key, t in dead.reclaim_acks.items() if t < tick - ACK_TICKS]:
                del dead.reclaim_acks[key]
            keys = sorted(dead.closed)
            reports = [dead.closed[key] for key in keys]
            acks = sorted(dead.reclaim_acks)
            self.handshaking[row] = bool(keys or acks)
            parts["closed_to"] += [np.array([j for j, _ in keys], dtype=np.int64)]
            parts["closed_link"] += [
                np.array([(e, len(r.cells)) for (_, e), r in zip(keys, reports, strict=True)],
                         dtype=np.int64).reshape(-1, 2)
            ]  # fmt: skip
            parts["closed_cells"] += [r.cells for r in reports]
            parts["closed_rho"] += [r.rho for r in reports]
            parts["reclaimed_to"] += [np.array([i for i, _ in acks], dtype=np.int64)]
            parts["reclaimed_epoch"] += [np.array([e for _, e in acks], dtype=np.int64)]
            per_row["closed"][k] = len(keys)
            per_row["cells"][k] = sum(len(r.cells) for r in reports)
            per_row["acks"][k] = len(acks)
        starts = {
            k: np.concatenate([[0], np.cumsum(v)]).astype(np.int64) for k, v in per_row.items()
        }
        empty = {"closed_link": np.zeros((0, 2), dtype=np.int64), "closed_rho": np.zeros((0, 2))}
        by = {"closed_to": "closed", "closed_link": "closed", "closed_cells": "cells"}
        by |= {"closed_rho": "cells", "reclaimed_to": "acks", "reclaimed_epoch": "acks"}
        out = {}
        for name, got in parts.items():
            nonempty = [a for a in got if len(a)]
            values = np.concatenate(nonempty) if nonempty else empty.get(name, _NONE)
            out[f"stream.{name}"] = Column(values, starts[by[name]])
        return out

    # -- receiving -------------------------------------------------------------------------

    def receive(
        self, table: FrameTable, pair_row: IntArray, pair_frame: IntArray, tick: int
    ) -> None:
        """Credit the frames of `table` delivered to rows: frame pair_frame[k] to row
        pair_row[k], sorted by row, then sender, a sender at most once per row (`tick`: now).

        A frame no newer than one already taken from its sender (late, or a duplicate) is
        counted in `stale` and changes nothing. A frame that names the row credits sigma - rho
        on the cells it carries; one that no longer does closes the link at the row; what the
        frames settle of the rows' own dead links is taken back.
        """
        if not len(pair_row):
            return
        sender = table.sender[pair_frame]
        seq = table.seq()[pair_frame]
        stale = seq <= self.seen[pair_row, sender]
        if stale.any():
            np.add.at(self.counts["stale"], pair_row[stale], 1)
            fresh = ~stale
            pair_row, pair_frame, sender, seq = (
                pair_row[fresh], pair_frame[fresh], sender[fresh], seq[fresh]
            )  # fmt: skip
            if not len(pair_row):
                return
        self.seen[pair_row, sender] = seq
        self.seen_tick[pair_row, sender] = tick
        me = self.ids[pair_row]
        seen_me = self._note_heard_of_me(table, pair_row, pair_frame, sender, me)
        if table.has("stream.reclaimed_to"):
            self._take_acks(table, pair_row, pair_frame, sender, me)
        self._credit(table, pair_row, pair_frame, sender, seq, me)
        self._reclaim(table, pair_row, pair_frame, sender, seen_me, me, tick)

    def _note_heard_of_me(
        self,
        table: FrameTable,
        pair_row: IntArray,
        pair_frame: IntArray,
        sender: IntArray,
        me: IntArray,
    ) -> IntArray:
        """What each frame's sender says of the row: the newest frame of the row's it took
        (returned; -1 for none), and how far it is synced on its link from the row."""
        at, found = find_id(table.column("stream.from"), pair_frame, me)
        link = table.column("stream.from_link").values
        said = link[at] if len(link) else np.full((len(at), 3), -1, dtype=np.int64)
        said = np.where(found[:, None], said, -1)
        slot = self.out_slot[pair_row, sender]
        has = slot >= 0
        safe = np.maximum(slot, 0)
        newer = has & (said[:, 1] == self.outs.epoch[safe]) & (said[:, 2] > self.outs.synced[safe])
        self.outs.synced[slot[newer]] = said[newer, 2]
        return np.asarray(said[:, 0], dtype=np.int64)

    def _take_acks(
        self,
        table: FrameTable,
        pair_row: IntArray,
        pair_frame: IntArray,
        sender: IntArray,
        me: IntArray,
    ) -> None:
        """A sender that says it took a dead link's rest back: the row stops reporting it."""
        to, epochs = table.column("stream.reclaimed_to"), table.column("stream.reclaimed_epoch")
        some = np.flatnonzero(to.counts[pair_frame])  # few frames say any
        for row, f, j, i in zip(pair_row[some].tolist(), pair_frame[some].tolist(),
                                sender[some].tolist(), me[some].tolist(), strict=True):  # fmt: skip
            mine = to.of(f) == i
            if mine.any():
                for e in epochs.of(f)[mine].tolist():
                    self.dead[row].closed.pop((j, int(e)), None)

    def _credit(
        self,
        table: FrameTable,
        pair_row: IntArray,
        pair_frame: IntArray,
        sender: IntArray,
        seq: IntArray,
        me: IntArray,
    ) -> None:
        """Credit sigma - rho on the cells each frame that names its row carries."""
        at, named = find_id(table.column("stream.to"), pair_frame, me)
        to_link = table.column("stream.to_link").values
        epoch = np.where(named, to_link[at, 0], -1) if len(to_link) else np.full(len(at), -1)
        base = np.where(named, to_link[at, 1], -1) if len(to_link) else np.full(len(at), -1)
        slot = self.in_slot[pair_row, sender]
        ends = np.flatnonzero((slot >= 0) & (self.ins.epoch[np.maximum(slot, 0)] != epoch))
        for k in ends.tolist():  # the sender no longer sends to the row on that link
            self._close_in(int(pair_row[k]), int(sender[k]))
        ok = np.flatnonzero(named & (epoch >= self.since[pair_row]))
        if not len(ok):
            return
        row, j, f = pair_row[ok], sender[ok], pair_frame[ok]
        slot = self.in_slot[row, j]
        new = np.flatnonzero(slot < 0)
        if len(new):
            slot[new] = self._open_in(row[new], j[new], epoch[ok][new])
        if table.has("stream.base_to"):
            self._take_baselines(table, row, f, slot)
        cells = table.column("stream.cells")
        credit(
            row, slot, cells.starts[f], cells.counts[f], cells.values,
            table.column("stream.sigma").values,
            links=(self.ins.cells["known"], self.ins.cells["rho"]),
            rows=(self.mass, self._total, self.credited),
        )  # fmt: skip
        upto = whole_key(seq[ok], self.c)
        if table.has("stream.upto"):  # a cut frame: synced up to its last cell's key
            cut = table.column("stream.upto")
            has = cut.counts[f] > 0
            upto[has] = np.minimum(upto[has], cut.values[cut.starts[f[has]]])
        in_sync = self.ins.synced[slot] >= base[ok]
        self.ins.synced[slot[in_sync]] = np.maximum(self.ins.synced[slot[in_sync]], upto[in_sync])

    def _open_in(self, row: IntArray, j: IntArray, epoch: IntArray) -> IntArray:
        """New links j -> row of these epochs: rho unknown everywhere, synced just before."""
        pool = self.ins
        slots = pool.alloc(len(row))
        self.in_slot[row, j] = slots
        for k, other, e in zip(row.tolist(), j.tolist(), epoch.tolist(), strict=True):
            self.dead[k].first.setdefault(other, e)
        pool.row[slots], pool.other[slots] = row, j
        pool.epoch[slots], pool.synced[slots] = epoch, whole_key(epoch - 1, self.c)
        pool.cells["rho"][slots] = 0.0
        pool.cells["known"][slots] = False
        pool.cells["start"][slots] = 0.0
        return slots

    def _close_in(self, row: int, j: int) -> None:
        """Link j -> row is closed at the row for good: it reports the final rho until j
        takes the rest back."""
        pool, slot = self.ins, int(self.in_slot[row, j])
        known = pool.cells["known"][slot]
        cells = np.flatnonzero(known)
        rho = pool.cells["rho"][slot]
        self.dead[row].closed[(j, int(pool.epoch[slot]))] = _Report(
            cells, rho[cells], self._credited_on(slot)
        )
        self._settle(row, j, self._gained_on(slot))
        self.handshaking[row] = True
        self.in_slot[row, j] = -1
        pool.release(np.array([slot]))

    def _gained_on(self, slot: int) -> FloatArray:
        """(y, z) per cell credited on in-link `slot` so far: rho less the baseline, where
        known."""
        pool = self.ins
        gained: FloatArray = pool.cells["rho"][slot] - pool.cells["start"][slot]
        gained[~pool.cells["known"][slot]] = 0.0
        return gained

    def _settle(self, row: int, other: int, net: FloatArray) -> None:
        """Add `net` (cells, 2) to what row's finished links with `other` brought it."""
        settled = self.dead[row].settled
        if other in settled:
            settled[other] += net
        else:
            settled[other] = net.copy()

    def _credited_on(self, slot: int) -> float:
        """Information (z) credited on in-link `slot` so far: rho less the baseline."""
        return float(np.add.reduce(self._gained_on(slot)[:, 1]))

    def _sent_cells(self, slot: int) -> FloatArray:
        """(y, z) per cell sent on out-link `slot` so far: sigma less the baseline."""
        row = int(self.outs.row[slot])
        sent: FloatArray = self.sigma[row] - self.outs.cells["baseline"][slot]
        return sent

    def _sent_on(self, slot: int) -> float:
        """Information (z) sent on out-link `slot` so far."""
        return float(np.add.reduce(self._sent_cells(slot)[:, 1]))

    def _take_baselines(
        self, table: FrameTable, row: IntArray, f: IntArray, slot: IntArray
    ) -> None:
        """Start rho from the baseline on the cells a frame brings one for and the row did not
        know."""
        to, sizes = table.column("stream.base_to"), table.column("stream.base_sizes")
        cells = table.column("stream.base_cells")
        take_baselines(
            self.ids[row], f, slot, np.asarray(to.values, dtype=np.int64), to.starts,
            np.asarray(sizes.values, dtype=np.int64), np.asarray(cells.values, dtype=np.int64),
            cells.starts, np.ascontiguousarray(table.column("stream.base").values),
            self.ins.cells["rho"], self.ins.cells["start"], self.ins.cells["known"],
        )  # fmt: skip

    def _reclaim(
        self,
        table: FrameTable,
        pair_row: IntArray,
        pair_frame: IntArray,
        sender: IntArray,
        seen_me: IntArray,
        me: IntArray,
        tick: int,
    ) -> None:
        """Take back what the rows' dead links to these frames' senders still carried (few:
        done row by row, each row's in sender order, then in epoch order)."""
        reports = table.column("stream.closed_to")
        maybe = self.closing_to[pair_row, sender]
        if len(reports.values):
            maybe |= reports.counts[pair_frame] > 0
        todo = np.flatnonzero(maybe)
        if not len(todo):
            return
        amounts: dict[int, list[FloatArray]] = {}
        for k in todo.tolist():
            row, i, f = int(pair_row[k]), int(sender[k]), int(pair_frame[k])
            dead = self.dead[row]
            mine = dead.closing.get(i, {})
            reported = self._reports_for(table, f, int(me[k]))
            for e in reported:
                if e not in mine:
                    dead.reclaim_acks[(i, e)] = tick  # taken back already: say so again
            for e in sorted(mine):
                c, report = mine[e], reported.get(e)
                if report is None and int(seen_me[k]) < c.closed_seq:
                    continue  # i may still hold that link: wait
                amount = c.sigma - c.baseline
                if report is not None:
                    cells, rho = report
                    amount[cells] = c.sigma[cells] - rho
                amounts.setdefault(row, []).append(amount)
                self._settle(row, i, amount)
                del mine[e]
                dead.reclaim_acks[(i, e)] = tick
            if dead.reclaim_acks:
                self.handshaking[row] = True
            if not mine:
                dead.closing.pop(i, None)
                self.closing_to[row, i] = False
        for row, taken in amounts.items():
            back = np.zeros((self.c, 2))
            for amount in taken:
                back += amount
            self.mass[row] = self.mass[row] + back
            total = np.sum(taken, axis=(0, 1))
            self.credited[row] += total
            self.reclaimed[row] += total

    @staticmethod
    def _reports_for(table: FrameTable, f: int, me: int) -> dict[int, tuple[IntArray, FloatArray]]:
        """The closed-link reports in frame f meant for sensor `me`, by epoch."""
        to = table.column("stream.closed_to").of(f)
        if not len(to) or me not in to.tolist():
            return {}
        link = table.column("stream.closed_link").of(f)
        starts = np.concatenate([[0], np.cumsum(link[:, 1])]).tolist()
        cells = table.column("stream.closed_cells").of(f)
        rho = table.column("stream.closed_rho").of(f)
        out = {}
        for k in np.flatnonzero(to == me).tolist():
            lo, hi = starts[k], starts[k + 1]
            out[int(link[k, 0])] = (cells[lo:hi].astype(np.int64), rho[lo:hi])
        return out

    def undo(self, row: int, j: int) -> None:
        """Sensor j is gone (its token went, or a newer incarnation of it was heard): row `row`
        undoes it. It takes back all it ever sent j and gives back all it credited from j,
        over every link between them, live, dying or finished, so that it holds what it would
        hold had it never exchanged with j (flow updating, DESIGN.md §3.5); the links go, and
        what j said of them is forgotten. Rounding left by the subtraction (|z| under `DUST`
        of the row's largest) is dropped, and counted (`dust`)."""
        dead = self.dead[row]
        dead.first.pop(j, None)
        net = self._net(row, j)
        dead.settled.pop(j, None)
        out = int(self.out_slot[row, j])
        if out >= 0:
            self.out_slot[row, j] = -1
            self.outs.release(np.array([out]))
        dead.closing.pop(j, None)  # what it sent on them, less what it took back: in `net`
        self.closing_to[row, j] = False
        into = int(self.in_slot[row, j])
        if into >= 0:
            self.in_slot[row, j] = -1
            self.ins.release(np.array([into]))
        for key in [k for k in dead.closed if k[0] == j]:
            del dead.closed[key]  # what it credited on them: in `net`
        for key in [k for k in dead.reclaim_acks if k[0] == j]:
            del dead.reclaim_acks[key]
        self.seen[row, j] = -1
        self.seen_tick[row, j] = NEVER
        if not net.any():
            return
        self.counts["undone"][row] += 1
        mass = self.mass[row]
        mass -= net
        z = mass[:, 1]
        dust = np.abs(z) <= DUST * np.abs(z).max()
        self.dust[row] += mass[dust].sum(axis=0)
        mass[dust] = 0.0

    # -- what it knows ---------------------------------------------------------------------

    def estimate(self, rows: IntArray | slice = slice(None)) -> tuple[FloatArray, FloatArray]:
        """(y / z, z) of `rows`: the estimate and the confidence. Where z is below `min_z`
        (an undo leaves what it took from others' hands to cancel out, above and below zero,
        DESIGN.md §3.5) the estimate is the one last pushed there (NaN where none ever was)."""
        y, z = self.mass[rows, :, 0], self.mass[rows, :, 1]
        out = np.array(self.last_pushed[rows], dtype=np.float64)
        np.divide(y, z, out=out, where=z > self.min_z)
        return out, z.copy()

    def books(self, row: int) -> dict[str, float]:
        """Row `row`'s share of the swarm's books (`agents.stream_books.swarm_mass_error`)."""
        held = self.mass[row].sum(axis=0)
        counts = {k: float(v[row]) for k, v in self.counts.items() if k != "stale"}
        return counts | {
            "injected_y": float(self.injected[row, 0]),
            "injected_z": float(self.injected[row, 1]),
            "held_y": float(held[0]),
            "held_z": float(held[1]),
            "sent_y": float(self.sent[row, 0]),
            "sent_z": float(self.sent[row, 1]),
            "credited_y": float(self.credited[row, 0]),
            "credited_z": float(self.credited[row, 1]),
            "reclaimed_z": float(self.reclaimed[row, 1]),
            "restored_y": float(self.restored[row, 0]),
            "restored_z": float(self.restored[row, 1]),
            "own_z": float(np.add.reduce(self.own[row, :, 1])),
            "dust_z": float(self.dust[row, 1]),
            "since": float(self.since[row]),
            "closing": float(sum(map(len, self.dead[row].closing.values()))),
        }

    def link_books(self, row: int) -> dict[str, list[list[float]]]:
        """Both ends' view of every link row `row` is on, as information (z) totals: what it
        sent on each of its links (live and dead, not yet taken back) and what it credited on
        each link into it."""
        dead = self.dead[row]
        outs = [(i, int(s)) for i, s in enumerate(self.out_slot[row].tolist()) if s >= 0]
        ins = [(j, int(s)) for j, s in enumerate(self.in_slot[row].tolist()) if s >= 0]
        return {
            "out": [[i, int(self.outs.epoch[s]), self._sent_on(s)] for i, s in outs],
            "closing": [
                [i, e, float(np.add.reduce(c.sigma[:, 1] - c.baseline[:, 1]))]
                for i, by_epoch in dead.closing.items()
                for e, c in by_epoch.items()
            ],
            "into": [[j, int(self.ins.epoch[s]), self._credited_on(s)] for j, s in ins],
            "closed": [[j, e, r.credited] for (j, e), r in dead.closed.items()],
            "net": [[j, e, self._net_z(row, j)] for j, e in sorted(dead.first.items())],
        }

    def _net(self, row: int, j: int) -> FloatArray:
        """(y, z) per cell that all that passed between row `row` and sensor j brought the
        row: its finished links' (`settled`), less what its live out-link sent, plus what its
        live in-link credited; what an undo of j takes from it (`undo`)."""
        settled = self.dead[row].settled.get(j)
        net = np.zeros((self.c, 2)) if settled is None else settled.copy()
        out, into = int(self.out_slot[row, j]), int(self.in_slot[row, j])
        if out >= 0:
            net -= self._sent_cells(out)
        if into >= 0:
            net += self._gained_on(into)
        return net

    def _net_z(self, row: int, j: int) -> float:
        """The information (z) of `_net`."""
        return float(np.add.reduce(self._net(row, j)[:, 1]))

    # -- the books of a whole swarm ----------------------------------------------------------

    def swarm_books(self) -> tuple[float, float]:
        """(mass error, stranded share) for a batch that holds both ends of every link (the
        reference's whole swarm): |held + in flight - taken in| of the information (z),
        relative to what was taken in, and what dead links carry uncredited, relative to the
        same (`agents.stream_books.swarm_mass_error` and `stranded_mass`, without the
        per-sensor books: vectorised over the live links, the few dead ones in Python)."""
        taken = float(self.injected[:, 1].sum() + self.restored[:, 1].sum())
        if taken <= 0:
            return 0.0, 0.0
        held = float(self.mass[:, :, 1].sum() + self.dust[:, 1].sum())
        ids = self.ids
        outs, ins = np.flatnonzero(self.outs.live), np.flatnonzero(self.ins.live)
        sent = np.add.reduce(
            self.sigma[self.outs.row[outs], :, 1] - self.outs.cells["baseline"][outs, :, 1], axis=1
        )
        got = np.add.reduce(
            self.ins.cells["rho"][ins, :, 1] - self.ins.cells["start"][ins, :, 1], axis=1
        )
        out_key = _link_keys(
            ids[self.outs.row[outs]], self.outs.other[outs], self.outs.epoch[outs], self.n
        )
        in_key = _link_keys(
            self.ins.other[ins], ids[self.ins.row[ins]], self.ins.epoch[ins], self.n
        )
        credited: dict[int, float] = dict(zip(in_key.tolist(), got.tolist(), strict=True))
        dead_sent: dict[int, float] = {}
        for row, dead in enumerate(self.dead):
            me = int(ids[row])
            for (j, e), report in dead.closed.items():
                credited[_link_key(j, me, e, self.n)] = report.credited
            for i, by_epoch in dead.closing.items():
                for e, c in by_epoch.items():
                    dead_sent[_link_key(me, i, e, self.n)] = float(
                        np.add.reduce(c.sigma[:, 1] - c.baseline[:, 1])
                    )
        order = np.argsort(in_key)
        at = np.minimum(np.searchsorted(in_key[order], out_key), max(len(in_key) - 1, 0))
        live = np.zeros(len(out_key))
        if len(in_key):
            hit = in_key[order][at] == out_key
            live[hit] = got[order][at][hit]
        for k in np.flatnonzero(live == 0).tolist():  # credited on a link the receiver closed
            live[k] = credited.get(int(out_key[k]), 0.0)
        stranded = sum(z - credited.get(key, 0.0) for key, z in dead_sent.items())
        in_flight = float(np.sum(sent - live)) + stranded
        return abs(held + in_flight - taken) / taken, stranded / taken


def _link_keys(src: IntArray, dst: IntArray, epoch: IntArray, n: int) -> IntArray:
    """One int per link (sender, receiver, epoch): a key to match its two ends by."""
    return (src * n + dst) * (1 << 32) + epoch


def _link_key(src: int, dst: int, epoch: int, n: int) -> int:
    return (src * n + dst) * (1 << 32) + epoch
