"""What a sensor computes, for a batch of sensors held as rows: one tick's maths, sans-IO.

`SensorRows` holds the state of R sensors, one row each, and does a tick's steps for a group of
them at once (DESIGN.md §2.9): `begin` (readings folded into the streaming filter, the
beacons), `after_beacons` (N_i(t) from the beacons heard, whom to send to, the flocking
control of eq 40, the per-tick filters' graphs, the first round's frames), `after_round` (each
round's frames credited and stepped, the next round's frames; after the last, temporal fusion).
Frames go out and come in as tables (`protocol.frame_table`); what each row heard is a list of
(row, frame) pairs. A row's numbers depend only on its own state and the frames delivered to
it, never on another row's, so a row computes the same in a batch of one sensor, of a host's
sensors or of the whole swarm.

The reference simulation is one batch of every sensor, fed by an in-memory radio; a sensor
host is one batch of its own sensors, fed by the frames Zenoh brought. Both call this, so in
lockstep they agree to the last bit by construction (what is checked against an independent
plain oracle is this maths itself: `tests/agents/oracle.py`).

The group: the rows that begin a tick together (every live row, as a rule). Its later steps
may leave out some of its rows (a row paused, or killed, mid-tick); a row left out does
nothing and is told nothing, and its tick is dropped (`drop`).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.coverage import CoveragePath
from coopsense.agents.flocking import FlockingParams, flocking_control
from coopsense.agents.fusion import STREAM, TemporalFusion, scenario_maps
from coopsense.agents.link_memory import LinkMemory
from coopsense.agents.stream_rows import StreamRows
from coopsense.agents.tick_filters import PaperRows, RatioRows, delivered
from coopsense.agents.user_rows import UserRows
from coopsense.protocol.frame_table import Column, FrameTable, expand
from coopsense.protocol.frames import Beacon, RoundFrame
from coopsense.protocol.scenario import Scenario

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
FUSION_PARTS = ("weighted_num", "weighted_den", "normal_sum", "normal_count")


@dataclass
class Saved:
    """A row's checkpoint: the per-tick filters' temporal sums by (filter, part), the
    streaming filter's own readings (None: it does not run, or a checkpoint without them),
    each user filter's state by its map's name."""

    fusion: dict[tuple[str, str], FloatArray]
    own: FloatArray | None
    users: dict[str, dict[str, FloatArray]]


BoolArray = NDArray[np.bool_]


def checkpoint_due(completed: int, last: int, every: int) -> bool:
    """Whether a sensor that has just completed tick `completed`, its last checkpoint taken at
    tick `last` (-1: none), takes one now: once in every `emulator.checkpoint_every` ticks."""
    return completed // every > last // every


LATE_BEACON_TICKS = 2  # real time: how old a late beacon may be and still place a neighbour
_NONE = np.zeros(0, dtype=np.int64)


@dataclass
class Readings:
    """A group's readings of a tick: rows[k]'s are at at[k]:at[k + 1] (cells ascending)."""

    at: IntArray
    cells: IntArray
    values: FloatArray
    variances: FloatArray

    @property
    def row(self) -> IntArray:
        """The group row (0..) of each reading."""
        return np.repeat(np.arange(len(self.at) - 1, dtype=np.int64), np.diff(self.at))

    def take(self, k: IntArray) -> Readings:
        """The readings of group rows `k` (ascending), as a group of their own."""
        counts = np.diff(self.at)[k]
        at = np.zeros(len(k) + 1, dtype=np.int64)
        np.cumsum(counts, out=at[1:])
        pick = np.repeat(self.at[k], counts) + np.arange(int(at[-1])) - np.repeat(at[:-1], counts)
        return Readings(at, self.cells[pick], self.values[pick], self.variances[pick])


@dataclass
class _Tick:
    """What a group's tick keeps between its steps (rows numbered within the group)."""

    tick: int
    rows: IntArray  # the batch rows of the group, ascending
    q: FloatArray
    p: FloatArray
    readings: Readings
    # each group row's round: rows that began together need not end their rounds together
    # (a round delivered again to one sensor alone, real time's clocks)
    rounds: IntArray
    # after the beacons: the neighbours heard (group row, sender), sorted so
    near_row: IntArray = field(default_factory=lambda: _NONE)
    near_sender: IntArray = field(default_factory=lambda: _NONE)
    receivers: BoolArray | None = None  # (rows, n): D of each row
    paper: PaperRows | None = None
    ratio: RatioRows | None = None


class SensorRows:
    """The sensors `ids` (row k is sensor ids[k]) of `scenario`: their filters, link memory,
    flocking; `filters` the built-in filters they run (None: `consensus.maps`)."""

    def __init__(
        self, scenario: Scenario, ids: IntArray, *, filters: tuple[str, ...] | None = None
    ) -> None:
        self.scenario = scenario
        sc, cons = scenario, scenario.consensus
        self.ids = np.asarray(ids, dtype=np.int64)
        r = len(self.ids)
        self.n, self.c, self.dims = sc.sensors.count, sc.grid.n_cells, sc.sensors.dims
        self.rounds = cons.iterations
        self.realtime = sc.emulator.timing == "realtime"
        chosen = cons.maps if filters is None else filters
        self.map_names = scenario_maps(cons, chosen)
        self.runs_paper = "design1" in chosen or "design2" in chosen
        self.runs_ratio = "ratio" in chosen
        per_tick = [f for f in ("design1", "design2") if self.runs_paper]
        per_tick += ["ratio"] * self.runs_ratio
        self.fusion = {f: TemporalFusion(r * self.c) for f in per_tick}
        self.stream = StreamRows.of(sc, self.ids) if STREAM in chosen else None
        self.counts: list[Counter[str]] = [Counter() for _ in range(r)]
        self.users = UserRows(sc, self.ids, self.counts)
        self.sends_on_links = self.stream is not None or self.users.wants_links
        self.memory = LinkMemory(r, self.n, self.dims)
        self.incarnation = np.zeros(r, dtype=np.int64)
        # per row, for `coopsense watch`: gauges of the last tick, and a count
        self.gauges = {k: np.zeros(r, dtype=np.int64) for k in ("neighbours", "receivers")}
        self.late_beacon_neighbours = np.zeros(r, dtype=np.int64)
        self.path = CoveragePath(sc)
        self.params = FlockingParams.from_scenario(sc)
        self.ticks: dict[int, _Tick] = {}  # by batch row: the tick it is in, if any
        self.local = np.full(r, -1, dtype=np.int64)  # batch row -> its row in its group

    def __len__(self) -> int:
        return len(self.ids)

    # -- a row's life ----------------------------------------------------------------------

    def start(self, row: int, tick: int) -> None:
        """Row `row`'s sensor heard of its first tick (this incarnation's)."""
        if self.stream is not None:
            self.stream.start(row, tick)
        self.users.start(row, tick)

    def reset(self, row: int) -> None:
        """Row `row` starts afresh (a sensor started again: what it held went with it)."""
        self.drop(row)
        if self.stream is not None:
            self.stream.reset(row)
        for tf in self.fusion.values():
            span = slice(row * self.c, (row + 1) * self.c)
            tf.weighted_num[span] = tf.weighted_den[span] = 0.0
            tf.normal_sum[span] = tf.normal_count[span] = 0.0
        self.counts[row].clear()
        self.users.reset(row)
        mem = self.memory
        for a in (mem.last_heard, mem.last_missed, mem.beacon_tick):
            a[row] = np.iinfo(np.int64).min // 2
        mem.beacon_q[row] = mem.beacon_p[row] = 0.0

    def drop(self, row: int) -> None:
        """Row `row` abandons the tick it is in (a pause, a kill)."""
        self.ticks.pop(row, None)
        self.local[row] = -1

    def undo(self, row: int, sender: int) -> None:
        """Row `row` learnt that `sender` is gone (its token went, or a newer incarnation of
        it was heard): the streaming filter undoes it (`StreamRows.undo`), the user filters
        forget their links with it."""
        if self.stream is not None:
            self.stream.undo(row, sender)
        self.users.forget(row, sender)

    def reborn(self, row: int) -> None:
        """Row `row` goes on as a new incarnation that its neighbours may have undone (a
        pause): the streaming filter starts again from its own readings."""
        self.drop(row)
        if self.stream is not None:
            self.stream.reborn(row)

    def saved(self, row: int) -> Saved:
        """What a checkpoint keeps of row `row` (copies): every per-tick filter's temporal
        sums, the streaming filter's own readings (its own only: the mass it held of others'
        is theirs again once they undo it), each user filter's state."""
        span = slice(row * self.c, (row + 1) * self.c)
        fusion = {
            (name, part): getattr(tf, part)[span].copy()
            for name, tf in self.fusion.items()
            for part in FUSION_PARTS
        }
        own = None if self.stream is None else self.stream.own[row].copy()
        return Saved(fusion, own, self.users.state(row))

    def take_saved(self, row: int, saved: Saved) -> None:
        """Row `row`, before its first tick, starts from `saved` (its streaming own readings
        counted as put in anew, `StreamRows.restore`)."""
        span = slice(row * self.c, (row + 1) * self.c)
        for (name, part), value in saved.fusion.items():
            getattr(self.fusion[name], part)[span] = value
        if self.stream is not None and saved.own is not None:
            self.stream.restore(row, saved.own)
        self.users.restore(row, saved.users)

    def neighbour_gone(self, sender: int) -> None:
        """Sensor `sender`'s token went (crashed, frozen): from the next tick no row holds it
        among its receivers until its beacon is heard again (`LinkMemory.gone`)."""
        self.neighbour_gone_all(np.array([sender], dtype=np.int64))

    def neighbour_gone_all(self, senders: IntArray) -> None:
        """`neighbour_gone` of each of `senders`."""
        self.memory.gone(senders)

    # -- a tick ----------------------------------------------------------------------------

    def begin(
        self, rows: IntArray, tick: int, q: FloatArray, p: FloatArray, readings: Readings
    ) -> FrameTable:
        """Rows `rows` (ascending) begin tick `tick` from their true state (q, p), one row
        each, and their readings: fold them in, and return their beacons."""
        t = _Tick(tick, rows, q, p, readings, np.zeros(len(rows), dtype=np.int64))
        for k, row in enumerate(rows.tolist()):
            self.ticks[row] = t
            self.local[row] = k
        if self.stream is not None and len(readings.cells):
            self.stream.inject(rows[readings.row], readings.cells, readings.values,
                               readings.variances)  # fmt: skip
        if self.users:
            self.users.sense(rows, tick, readings.at, readings.cells, readings.values,
                             readings.variances)  # fmt: skip
        g = len(rows)
        each = np.arange(g + 1, dtype=np.int64)
        columns = {
            "q": Column(q.reshape(-1), each * self.dims),
            "p": Column(p.reshape(-1), each * self.dims),
        }
        if self.runs_paper:  # the paper filters' graphs and weights need them
            columns["paper.cells"] = Column(readings.cells, readings.at)
            columns["paper.variances"] = Column(readings.variances, readings.at)
        if self.users:
            columns |= self.users.beacon_columns(rows, tick)
        return self._table(Beacon, rows, tick, 0, np.zeros(g, dtype=np.int64), columns)

    def skip(self, rows: IntArray, tick: int, readings: Readings) -> None:
        """Real time: a tick rows `rows` will not run (their process fell behind). Its readings
        still go into the streaming filter; the per-tick filters never see them."""
        if self.stream is not None and len(readings.cells):
            self.stream.inject(rows[readings.row], readings.cells, readings.values,
                               readings.variances)  # fmt: skip
        if self.users:
            self.users.sense(rows, tick, readings.at, readings.cells, readings.values,
                             readings.variances, skipped=True)  # fmt: skip

    def after_beacons(
        self, rows: IntArray, beacons: FrameTable, pair_row: IntArray, pair_frame: IntArray
    ) -> tuple[FloatArray, FrameTable]:
        """The beacon round's end for rows `rows` of one group: the beacons heard (pair_row[k]
        heard beacons' frame pair_frame[k], sorted by row, then sender). Returns each row's
        control u (eq 40) and its first round's frame."""
        t = self._own_tick(rows)
        tick, k = t.tick, self.local[rows]
        near_row, sender = self.local[pair_row], beacons.sender[pair_frame]
        t.near_row, t.near_sender = near_row, sender
        self.gauges["neighbours"][rows] = np.bincount(near_row, minlength=len(t.rows))[k]
        q = beacons.column("q").values.reshape(-1, self.dims)[pair_frame]
        p = beacons.column("p").values.reshape(-1, self.dims)[pair_frame]
        self.memory.note_beacons(tick, pair_row, sender, q, p)
        if self.sends_on_links:
            t.receivers = self._receivers(rows, tick, t.q[k])
        controls = self._control(rows, tick, t, near_row, q, p)
        starts = np.searchsorted(near_row, np.arange(len(t.rows) + 1))
        if self.users:
            self.users.heard_beacons(beacons, pair_row, pair_frame)
            nbrs = [sender[starts[j] : starts[j + 1]] for j in k.tolist()]
            told = None
            if self.users.wants_links and t.receivers is not None:
                told = [np.flatnonzero(t.receivers[j]).astype(np.int64) for j in k.tolist()]
            self.users.begin_tick(rows, tick, nbrs, told)
        entries = t.readings
        if self.runs_paper:
            sc = self.scenario
            t.paper = PaperRows(
                self.n, self.c, entries.row, entries.cells, entries.values, entries.variances,
                near_row, sender, beacons, pair_frame, sc.c1w, sc.c2w,
            )  # fmt: skip
        if self.runs_ratio:
            t.ratio = RatioRows(
                self.n, self.c, len(t.rows), entries.row, entries.cells, entries.values,
                entries.variances, near_row, sender,
            )  # fmt: skip
        t.rounds[k] = 1
        return controls, self._round_frames(rows, t, 1)

    def _receivers(self, rows: IntArray, tick: int, q: FloatArray) -> BoolArray:
        """D of every row of the group for this tick (`LinkMemory.receivers`); rows of the
        group left out choose none."""
        sc, t = self.scenario, self.ticks[int(rows[0])]
        hold, r = sc.consensus.link_hold_ticks, sc.sensors.comm_range
        chosen = np.zeros((len(t.rows), self.n), dtype=bool)
        chosen[self.local[rows]] = self.memory.receivers(
            tick, q, self.ids[rows], hold, r, sc.dt, rows=rows, late_beacons=self.realtime
        )
        self.gauges["receivers"][rows] = chosen[self.local[rows]].sum(axis=1)
        return chosen

    def _control(
        self,
        rows: IntArray,
        tick: int,
        t: _Tick,
        near_row: IntArray,
        q_heard: FloatArray,
        p_heard: FloatArray,
    ) -> FloatArray:
        """Eq 40 for every row: its own state first, its neighbours' after it (in real time
        also the late ones, `_late_neighbours`), as one batch of rows."""
        k = self.local[rows]
        own_q, own_p = t.q[k], t.p[k]
        g = len(rows)
        pos = np.full(len(t.rows), -1, dtype=np.int64)
        pos[k] = np.arange(g)
        dst = pos[near_row]
        q_all, p_all = [own_q, q_heard], [own_p, p_heard]
        if self.realtime:
            late_dst, late_q, late_p = self._late_neighbours(rows, tick, own_q)
            dst = np.concatenate([dst, late_dst])
            q_all += [late_q]
            p_all += [late_p]
        order = np.argsort(dst, kind="stable")  # per row: the heard, then the late
        src = g + order
        q_t, p_t = self.path.leader(tick)
        return flocking_control(
            np.vstack(q_all), np.vstack(p_all), src, dst[order], q_t, p_t, self.params, n_out=g
        )

    def _late_neighbours(
        self, rows: IntArray, tick: int, own_q: FloatArray
    ) -> tuple[IntArray, FloatArray, FloatArray]:
        """Real time: the sensors whose beacon of one of the last LATE_BEACON_TICKS ticks came
        (in time or late) but whose beacon of this tick has not, each dead-reckoned to now
        and kept if that puts it within range (per row, by id). Without them, a radio slower
        than the beacon phase would leave every sensor alone and the flock would fall apart."""
        mem, sc = self.memory, self.scenario
        at = mem.beacon_tick[rows]
        late = (at >= tick - LATE_BEACON_TICKS) & (at != tick)
        late[np.arange(len(rows)), self.ids[rows]] = False
        k, j = np.nonzero(late)
        guess = mem.guess(tick, sc.dt, rows)[k, j]
        near = np.linalg.norm(guess - own_q[k], axis=1) <= sc.sensors.comm_range
        self.late_beacon_neighbours[rows] += np.bincount(k[near], minlength=len(rows))
        k, j = k[near], j[near]
        return k, guess[near], mem.beacon_p[rows[k], j]

    def after_round(
        self, rows: IntArray, frames: FrameTable, pair_row: IntArray, pair_frame: IntArray
    ) -> FrameTable | None:
        """The end of a round for rows `rows` of one group: the frames heard (from anyone in
        range; pairs sorted by row, then sender). The streaming filter credits them all; the
        per-tick filters step on the neighbours' (those heard at the beacon). Returns the next
        round's frames, or None after the last round (the tick is then done)."""
        t = self._tick_of(rows)
        tick, round_ = t.tick, self._round_of(rows, t)
        sender = frames.sender[pair_frame]
        self._note_heard(rows, tick, t, pair_row, sender)
        if self.stream is not None:
            self.stream.receive(frames, pair_row, pair_frame, tick)
        near = self._near(t, pair_row, sender)
        if t.paper is not None:
            t.paper.step(frames, self.local[pair_row[near]], pair_frame[near])
        if t.ratio is not None:
            t.ratio.step(frames, self.local[pair_row[near]], pair_frame[near])
        if self.users:
            self.users.receive(
                rows, tick, round_, frames, (pair_row[near], pair_frame[near]),
                (pair_row, pair_frame),
            )  # fmt: skip
        if round_ < self.rounds:
            t.rounds[self.local[rows]] = round_ + 1
            return self._round_frames(rows, t, round_ + 1)
        self._finish(rows, t)
        return None

    def _near(self, t: _Tick, pair_row: IntArray, sender: IntArray) -> IntArray:
        """Which pairs come from a neighbour of their row (heard at the beacon)."""
        _, found = delivered(t.near_row, t.near_sender, self.local[pair_row], sender, self.n)
        return np.flatnonzero(found)

    def _note_heard(
        self, rows: IntArray, tick: int, t: _Tick, pair_row: IntArray, sender: IntArray
    ) -> None:
        """Each row heard these senders this round, and missed the receivers it did not hear."""
        mem = self.memory
        mem.last_heard[pair_row, sender] = tick
        if t.receivers is None:
            return
        heard = np.zeros((len(rows), self.n), dtype=bool)
        pos = np.full(len(t.rows), -1, dtype=np.int64)
        pos[self.local[rows]] = np.arange(len(rows))
        heard[pos[self.local[pair_row]], sender] = True
        k, j = np.nonzero(t.receivers[self.local[rows]] & ~heard)
        mem.last_missed[rows[k], j] = tick

    def late_beacons(self, beacons: FrameTable, pair_row: IntArray, pair_frame: IntArray) -> None:
        """Real time: beacons of ticks gone by (pairs sorted by row). Their senders were heard,
        and a beacon newer than the last one heard still tells where its sender was (the link
        is slow, its sender not gone: counted as a miss)."""
        mem = self.memory
        sender, f_tick = beacons.sender[pair_frame], beacons.tick[pair_frame]
        np.maximum.at(mem.last_heard, (pair_row, sender), f_tick)
        newer = np.flatnonzero(f_tick > mem.beacon_tick[pair_row, sender])
        if not len(newer):
            return
        row, j, at, f = pair_row[newer], sender[newer], f_tick[newer], pair_frame[newer]
        np.maximum.at(mem.last_missed, (row, j), at)
        mem.last_heard[row, j] = at
        mem.beacon_q[row, j] = beacons.column("q").values.reshape(-1, self.dims)[f]
        mem.beacon_p[row, j] = beacons.column("p").values.reshape(-1, self.dims)[f]
        mem.beacon_tick[row, j] = at

    def late_frames(
        self, frames: FrameTable, pair_row: IntArray, pair_frame: IntArray, tick: int
    ) -> BoolArray:
        """Real time: round frames of rounds gone by, too late for the per-tick filters (pairs
        sorted by row, then sender, each sender's in the order sent; `tick`: now). Their
        senders were heard, and a running sum newer than the last one taken from its sender
        still carries what was missed. Returns, per pair, whether the streaming filter
        credited it (a stale one changes nothing)."""
        sender = frames.sender[pair_frame]
        np.maximum.at(self.memory.last_heard, (pair_row, sender), frames.tick[pair_frame])
        credited = np.zeros(len(pair_row), dtype=bool)
        if self.stream is None and not self.users:
            return credited
        # a sender's frames in the order sent (the one that no longer names a row must not
        # come before the ones that still did), one frame per sender and row at a time
        rank = _rank_in_runs(pair_row * self.n + sender)
        for r in range(int(rank.max(initial=-1)) + 1):
            these = np.flatnonzero(rank == r)
            if self.stream is not None:
                stale = self.stream.counts["stale"][pair_row[these]].copy()
                self.stream.receive(frames, pair_row[these], pair_frame[these], tick)
                credited[these] = self.stream.counts["stale"][pair_row[these]] == stale
            if self.users:
                self.users.receive_late(frames, pair_row[these], pair_frame[these])
        return credited

    def _finish(self, rows: IntArray, t: _Tick) -> None:
        """The tick's end: temporal fusion of the per-tick filters (eqs 28-30)."""
        k = self.local[rows]
        entries = t.readings
        mine = np.isin(entries.row, k)
        flat = t.rows[entries.row] * self.c + entries.cells
        if t.paper is not None:
            (e1, w1), (e2, w2) = t.paper.results()
            self.fusion["design1"].update(flat[mine], e1[mine], w1[mine])
            self.fusion["design2"].update(flat[mine], e2[mine], w2[mine])
        if t.ratio is not None:
            e_r, w_r = t.ratio.results()
            has = w_r[k] > 0
            j, cell = np.nonzero(has)
            self.fusion["ratio"].update(rows[j] * self.c + cell, e_r[k][has], w_r[k][has])
        if self.users:
            self.users.end_tick(rows, t.tick)
        for row in rows.tolist():
            self.drop(row)

    def _own_tick(self, rows: IntArray) -> _Tick:
        """The tick rows `rows` began together, as a group of their own when others of their
        group are not with them: what the beacon round's end builds (neighbours, receivers,
        the per-tick filters' graphs) is the group's, and the others' beacons end apart."""
        t = self._tick_of(rows)
        if len(rows) == len(t.rows):
            return t
        k = self.local[rows]
        own = _Tick(t.tick, rows, t.q[k], t.p[k], t.readings.take(k), t.rounds[k])
        for j, row in enumerate(rows.tolist()):
            self.ticks[row] = own
            self.local[row] = j
        return own

    def _tick_of(self, rows: IntArray) -> _Tick:
        t = self.ticks[int(rows[0])]
        if any(self.ticks.get(r) is not t for r in rows.tolist()):
            raise ValueError("rows of one step must have begun their tick together")
        return t

    def _round_of(self, rows: IntArray, t: _Tick) -> int:
        at = t.rounds[self.local[rows]]
        if (at != at[0]).any():
            raise ValueError("rows of one step must be in the same round of their tick")
        return int(at[0])

    def _round_frames(self, rows: IntArray, t: _Tick, round_: int) -> FrameTable:
        """Each row's frame of round `round_` of the tick."""
        tick = t.tick
        k = self.local[rows]
        columns: dict[str, Column] = {}
        whole = len(rows) == len(t.rows)
        if self.stream is not None:
            assert t.receivers is not None
            columns |= self.stream.send(
                rows, tick, round_, t.receivers if whole else t.receivers[k]
            )
        if t.paper is not None:
            columns |= _subset(t.paper.frame_columns(len(t.rows)), k, whole)
        if t.ratio is not None:
            columns |= _subset(t.ratio.frame_columns(), k, whole)
        if self.users:
            columns |= self.users.frame_columns(rows, tick, round_)
        degree = np.bincount(t.near_row, minlength=len(t.rows))[k]
        return self._table(RoundFrame, rows, tick, round_, np.minimum(degree, 0xFFFF), columns)

    def _table(
        self,
        kind: type[Beacon] | type[RoundFrame],
        rows: IntArray,
        tick: int,
        round_: int,
        degree: IntArray,
        columns: dict[str, Column],
    ) -> FrameTable:
        return FrameTable.of_columns(
            kind.LAYOUT, self.ids[rows], self.incarnation[rows], tick, round_, degree, columns
        )

    # -- what it knows ---------------------------------------------------------------------

    def maps(self, row: int) -> dict[str, tuple[FloatArray, FloatArray]]:
        """(estimate, confidence) of every map row `row` holds; NaN where nothing is known."""
        every = self.maps_of(np.array([row], dtype=np.int64))
        return {v: (est[0], conf[0]) for v, (est, conf) in every.items()}

    def maps_of(self, rows: IntArray) -> dict[str, tuple[FloatArray, FloatArray]]:
        """(estimates, confidences) of every map, (len(rows), C) each, rows in that order."""
        out = {}
        flat = (rows[:, None] * self.c + np.arange(self.c)).reshape(-1)
        shape = (len(rows), self.c)
        for f, tf in self.fusion.items():
            w, n = tf.weighted_den[flat].reshape(shape), tf.normal_count[flat].reshape(shape)
            out[f"{f}-weighted"] = (_ratio(tf.weighted_num[flat].reshape(shape), w), w)
            out[f"{f}-normal"] = (_ratio(tf.normal_sum[flat].reshape(shape), n), n)
        if self.stream is not None:
            out[STREAM] = self.stream.estimate(rows)
        if self.users:
            got = [self.users.estimate(int(row)) for row in rows.tolist()]
            for name in self.users.names:
                out[name] = (
                    np.vstack([g[name][0] for g in got]).reshape(shape),
                    np.vstack([g[name][1] for g in got]).reshape(shape),
                )
        return {v: out[v] for v in self.map_names}


def _ratio(num: FloatArray, den: FloatArray) -> FloatArray:
    out = np.full(num.shape, np.nan)
    np.divide(num, den, out=out, where=den > 0)
    return out


def _subset(columns: dict[str, Column], k: IntArray, whole: bool) -> dict[str, Column]:
    """The columns of the group's rows `k` (in that order; `whole`: all of them, as they are)."""
    if whole:
        return columns
    out = {}
    for name, col in columns.items():
        counts = col.counts[k]
        starts = np.zeros(len(k) + 1, dtype=np.int64)
        np.cumsum(counts, out=starts[1:])
        _, pos = expand(col.starts[k], counts)
        out[name] = Column(col.values[pos], starts)
    return out


def _rank_in_runs(keys: IntArray) -> IntArray:
    """Each element's rank within its run of equal keys (keys grouped, runs in order)."""
    if not len(keys):
        return _NONE
    change = np.ones(len(keys), dtype=bool)
    np.not_equal(keys[1:], keys[:-1], out=change[1:])
    starts = np.flatnonzero(change)
    run_start = np.repeat(starts, np.diff(np.append(starts, len(keys))))
    return np.arange(len(keys), dtype=np.int64) - run_start
