"""A host's sensors, sans-IO: messages in, messages out; no zenoh, no asyncio, no clock.

Each sensor runs a tick as a fixed sequence of phases, each ended by the bundle of frames the
radio delivered for it (or by a timeout, which is an empty bundle):

    IDLE --TickMsg--> BEACON --bundle(t, 0)--> ROUND 1 ... --bundle(t, L)--> IDLE
              emits Beacon         emits ControlMsg and RoundFrame(1)      fuses over time

The beacon bundle decides the tick's neighbours N_i(t) (eq 6 as the radio enforces it), the
flocking control (eq 40) and the consensus graphs; each round bundle advances every filter
that runs (`scenario.consensus.maps`) by one iteration with the frames that arrived. A frame of
another tick or round is stale: it is counted and kept out of the per-tick filters, never mixed
into the current round (in real time the streaming filter still credits it). A TickMsg that
arrives while a tick is still running waits its turn.

`SensorNodes` is that state machine for every sensor of a host at once. Each sensor keeps its
own phase, tick, queue and counts, and is fed and answers on its own; what they compute is
done in rows (`agents.sensor_rows`), for all the sensors that end the same phase in one call
together, so that the arithmetic is a few numpy calls for the host rather than many per
sensor. A sensor's numbers are its own row's, whichever others shared the call.
"""

from __future__ import annotations

import contextlib
import io
import zipfile
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.sensor_rows import (
    FUSION_PARTS,
    Readings,
    Saved,
    SensorRows,
    checkpoint_due,
)
from coopsense.protocol.frame_table import Column, FrameRef, FrameTable, gathered
from coopsense.protocol.frames import Beacon, ControlMsg, RoundFrame, TickMsg, WireMessage
from coopsense.protocol.messages import MapReply, f64
from coopsense.protocol.scenario import Scenario

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
Bundle = tuple[int, int, int, list[FrameRef]]  # (sensor, tick, round, the frames it heard)

_STREAM_OWN = "stream.own"  # a checkpoint's streaming own readings, (cells, 2)
_USER = "user."  # a checkpoint's user filter state: user.<map name>.<its name>


class Phase(Enum):
    IDLE = "idle"
    BEACON = "beacon"
    ROUND = "round"


@dataclass
class SensorState:
    """One sensor's place in its ticks: what a state machine of its own would hold."""

    sensor: int
    row: int
    counts: Counter[str]
    incarnation: int = 0
    phase: Phase = Phase.IDLE
    tick: int = -1
    round: int = 0
    completed_tick: int = -1
    heard_tick: int = -1  # the newest tick heard of (run, queued or skipped)
    pending: dict[int, TickMsg] = field(default_factory=dict)
    started: bool = False  # whether this incarnation heard of its first tick
    gone: set[int] = field(default_factory=set)  # sensors to undo as its next tick begins
    killed: dict[int, int] = field(default_factory=dict)  # sensor -> the tick it is out from
    quiet: set[int] = field(default_factory=set)  # undone, and heard of no more since
    saved_z: float = 0.0  # its own readings' information (z) in its last checkpoint
    checkpointed: tuple[int, bytes] | None = None  # (completed tick, checkpoint), the newest
    neighbours: list[int] = field(default_factory=list)


@dataclass
class _Ended:
    """A sensor's phase ended with these frames of it (fresh: for the phase, by sender)."""

    state: SensorState
    fresh: list[FrameRef]


@dataclass
class Said:
    """What sensors said in one call: tables of their beacons, controls and round frames, each
    table's rows one sensor each (its `sender`), in the order said."""

    tables: list[FrameTable] = field(default_factory=list)

    def __iadd__(self, other: Said) -> Said:
        self.tables += other.tables
        return self

    def messages(self) -> list[tuple[int, WireMessage]]:
        """Each message said, as an object (for a reader of one sensor's: tests, say)."""
        out: list[tuple[int, WireMessage]] = []
        for t in self.tables:
            kind = _KIND[t.layout.kind]
            for k in range(len(t)):
                msg = kind(
                    int(t.sender[k]), int(t.tick[k]), t.blocks_of(k),
                    incarnation=int(t.incarnation[k]), round_=int(t.round[k]),
                    degree=int(t.degree[k]),
                )  # fmt: skip
                out.append((msg.ident, msg))
        return out


_KIND: dict[int, type[WireMessage]] = {c.LAYOUT.kind: c for c in (Beacon, ControlMsg, RoundFrame)}


class SensorNodes:
    """The sensors `ids` of one host; feed them `on_ticks`, `on_bundles`, `on_timeouts`."""

    def __init__(self, scenario: Scenario, ids: Sequence[int]) -> None:
        self.scenario = scenario
        self.ids = sorted(ids)
        self.rows = SensorRows(scenario, np.array(self.ids, dtype=np.int64))
        self.n_cells = scenario.grid.n_cells
        self.n = scenario.sensors.count
        self.rounds = scenario.consensus.iterations
        self.map_names = self.rows.map_names
        self.states = {
            i: SensorState(i, row, self.rows.counts[row]) for row, i in enumerate(self.ids)
        }
        # per row and sender: the newest incarnation heard from it (plain ints: read per frame)
        self.heard_incarnation = [[0] * self.n for _ in self.ids]
        for i in self.ids:
            self.set_incarnation(i, 0)  # the gauge is there from the start, as in every reply

    def __getitem__(self, sensor: int) -> SensorState:
        return self.states[sensor]

    def set_incarnation(self, sensor: int, incarnation: int) -> None:
        st = self.states[sensor]
        st.incarnation = incarnation
        st.counts["incarnation"] = incarnation  # a gauge
        self.rows.incarnation[st.row] = incarnation

    # -- ticks --------------------------------------------------------------------------

    def on_ticks(self, msgs: Iterable[TickMsg]) -> Said:
        """New ticks from the world: each starts now, or waits behind its sensor's running one."""
        starting = []
        for msg in msgs:
            st = self.states.get(msg.sensor)
            if st is None or msg.tick <= st.completed_tick or msg.tick in st.pending:
                if st is not None:
                    st.counts["stale-tick"] += 1
                continue
            self._heard(st, msg.tick)
            if st.phase is not Phase.IDLE:
                st.pending[msg.tick] = msg
            else:
                starting.append((st, msg))
        return self._start(starting)

    def skip_ticks(self, msgs: Iterable[TickMsg]) -> None:
        """Real time, when the process fell behind: ticks these sensors will not run. Their
        readings still go into the streaming filter; the per-tick filters never see them."""
        for msg in msgs:
            st = self.states.get(msg.sensor)
            if st is None or msg.tick <= st.completed_tick:
                if st is not None:
                    st.counts["stale-tick"] += 1
                continue
            self._heard(st, msg.tick)
            self._first_tick(st, msg.tick)
            rows = np.array([st.row], dtype=np.int64)
            self.rows.skip(rows, msg.tick, _readings([msg]))
            st.counts["skipped-ticks"] += 1

    def _heard(self, st: SensorState, tick: int) -> None:
        """Count the ticks never heard of between the newest heard and `tick`: real time goes
        on while the router is away, and a sensor cut off from it loses those ticks (their
        readings too). The first tick of an incarnation counts none."""
        if st.heard_tick >= 0 and tick > st.heard_tick + 1:
            st.counts["missed-ticks"] += tick - st.heard_tick - 1
        st.heard_tick = max(st.heard_tick, tick)

    def _first_tick(self, st: SensorState, tick: int) -> None:
        """The first tick this incarnation hears of: a link into it born before was not its
        own but a previous incarnation's; the user filters are told (`SensorFilter.start`)."""
        if not st.started:
            st.started = True
            self.rows.start(st.row, tick)

    def _start(self, starting: list[tuple[SensorState, TickMsg]]) -> Said:
        """Begin these sensors' ticks, those of one tick together: their beacons."""
        said = Said()
        by_tick: dict[int, list[tuple[SensorState, TickMsg]]] = {}
        for st, msg in starting:
            by_tick.setdefault(msg.tick, []).append((st, msg))
        for tick, group in sorted(by_tick.items()):
            group.sort(key=lambda sm: sm[0].row)
            for st, _ in group:
                st.phase, st.tick, st.round = Phase.BEACON, tick, 0
                self._first_tick(st, tick)
                self._take_kills(st, tick)
                self._undo_gone(st)
                st.counts["frames-out"] += 1
            msgs = [m for _, m in group]
            rows = np.array([st.row for st, _ in group], dtype=np.int64)
            q = np.array([m.q for m in msgs], dtype=np.float64).reshape(len(msgs), -1)
            p = np.array([m.p for m in msgs], dtype=np.float64).reshape(len(msgs), -1)
            said.tables.append(self.rows.begin(rows, tick, q, p, _readings(msgs)))
        return said

    # -- bundles ------------------------------------------------------------------------

    def on_bundles(self, bundles: Iterable[Bundle]) -> Said:
        """The frames delivered to sensors: (sensor, tick, round, frames) each, an empty list
        a round nobody was heard. One that ends its sensor's phase advances it; the others are
        stale (in real time the streaming filter still credits what they carry)."""
        ended: dict[tuple[int, int], list[_Ended]] = {}
        late: list[tuple[SensorState, FrameRef]] = []
        for sensor, tick, round_, frames in bundles:
            st = self.states.get(sensor)
            if st is None:
                continue
            self._first_tick(st, tick)
            current = self._current_incarnations(st, frames)
            if st.phase is Phase.IDLE or (tick, round_) != (st.tick, st.round):
                st.counts["stale-bundle"] += 1
                late += [(st, f) for f in current if f.sender != sensor]
                continue
            fresh, stale = _split(current, tick, round_, sensor)
            st.counts["stale-frame"] += len(stale)
            st.counts["frames-in"] += len(fresh)
            late += [(st, f) for f in stale if f.sender != sensor]
            ended.setdefault((tick, round_), []).append(_Ended(st, fresh))
        if late:
            self._take_late(late)
        said = Said()
        for (_, round_), group in sorted(ended.items()):
            said += self._after_beacons(group) if round_ == 0 else self._after_round(group)
        return said

    def on_timeouts(self, sensors: Iterable[int]) -> Said:
        """The bundles of these sensors' phases did not come in time: go on without them."""
        empty: list[Bundle] = []
        for sensor in sensors:
            st = self.states.get(sensor)
            if st is not None and st.phase is not Phase.IDLE:
                st.counts["timeouts"] += 1
                empty.append((sensor, st.tick, st.round, []))
        return self.on_bundles(empty)

    def _current_incarnations(self, st: SensorState, frames: list[FrameRef]) -> list[FrameRef]:
        """Drop frames of an incarnation older than one heard from the same sender; on a
        newer one, forget the links with the old: a restarted sensor starts them afresh."""
        known = self.heard_incarnation[st.row]
        out = []
        for f in frames:
            had = known[f.sender]
            if f.incarnation < had:
                st.counts["old-incarnation"] += 1
                continue
            if f.incarnation > had:
                known[f.sender] = f.incarnation
                self.rows.undo(st.row, f.sender)
                st.gone.discard(f.sender)
            st.quiet.discard(f.sender)
            out.append(f)
        return out

    def _after_beacons(self, group: list[_Ended]) -> Said:
        """The beacon round's end: controls and the first round's frames."""
        said = Said()
        for part, table, pair_row, pair_frame in self._tables(group, Beacon):
            rows = np.array([e.state.row for e in part], dtype=np.int64)
            controls, frames = self.rows.after_beacons(rows, table, pair_row, pair_frame)
            for e in part:
                st = e.state
                st.neighbours = [f.sender for f in e.fresh]
                st.counts["neighbours"] = len(st.neighbours)  # a gauge, for `coopsense watch`
                st.counts["receivers"] = int(self.rows.gauges["receivers"][st.row])
                st.phase, st.round = Phase.ROUND, 1
                st.counts["frames-out"] += 1
            said.tables += [self._controls(part, controls), frames]
        return said

    def _controls(self, part: list[_Ended], u: FloatArray) -> FrameTable:
        """These sensors' controls of their tick, one row each."""
        dims = u.shape[1]
        each = np.arange(len(part) + 1, dtype=np.int64) * dims
        states = [e.state for e in part]
        return FrameTable(
            ControlMsg.LAYOUT,
            np.array([st.sensor for st in states], dtype=np.int64),
            np.array([st.incarnation for st in states], dtype=np.int64),
            np.array([st.tick for st in states], dtype=np.int64),
            np.zeros(len(part), dtype=np.int64),
            np.zeros(len(part), dtype=np.int64),
            {"u": Column(np.ascontiguousarray(u, dtype=np.float64).reshape(-1), each)},
        )

    def _after_round(self, group: list[_Ended]) -> Said:
        """A round's end: the next round's frames, or the tick's end (and the next tick)."""
        said = Said()
        done: list[SensorState] = []
        for part, table, pair_row, pair_frame in self._tables(group, RoundFrame):
            rows = np.array([e.state.row for e in part], dtype=np.int64)
            frames = self.rows.after_round(rows, table, pair_row, pair_frame)
            if frames is not None:
                for e in part:
                    e.state.round += 1
                    e.state.counts["frames-out"] += 1
                said.tables.append(frames)
            else:
                done += [e.state for e in part]
        starting = []
        for st in done:
            st.completed_tick = st.tick
            self._checkpoint_due(st)
            st.phase = Phase.IDLE
            st.counts["ticks"] += 1
            nxt = st.pending.pop(st.tick + 1, None)
            for old in [t for t in st.pending if t <= st.tick]:
                del st.pending[old]
            if nxt is not None:
                starting.append((st, nxt))
        said += self._start(starting)
        return said

    def _tables(
        self, group: list[_Ended], kind: type[Beacon] | type[RoundFrame]
    ) -> list[tuple[list[_Ended], FrameTable, IntArray, IntArray]]:
        """The sensors of `group` by the tick they began together (one call of the rows'
        maths each), each part with a table holding every frame its sensors heard and the
        (row, frame) pairs, sorted by row, then sender."""
        parts: dict[int, list[_Ended]] = {}
        for e in sorted(group, key=lambda e: e.state.row):
            parts.setdefault(id(self.rows.ticks[e.state.row]), []).append(e)
        out = []
        for part in parts.values():
            refs = [f for e in part for f in e.fresh]  # by row, each row's by sender
            pair_row = _ints([e.state.row for e in part for _ in e.fresh])
            if refs:
                table, pair_frame = gathered(refs)
            else:
                table, pair_frame = _empty(kind), _ints([])
            out.append((part, table, pair_row, pair_frame))
        return out

    def _take_late(self, late: list[tuple[SensorState, FrameRef]]) -> None:
        """Frames of a phase gone by (real time only): too late for the per-tick filters, but
        their senders were heard, a beacon still tells where its sender was, and a running sum
        newer than the last one taken from its sender still carries what was missed."""
        for kind in (Beacon, RoundFrame):
            mine = [(st, f) for st, f in late if f.kind == kind.LAYOUT.kind]
            if not mine:
                continue
            # by row, then sender, each sender's in the order sent
            mine.sort(key=lambda sf: (sf[0].row, sf[1].sender, sf[1].tick, sf[1].round))
            table, pair_frame = gathered([f for _, f in mine])
            pair_row = _ints([st.row for st, _ in mine])
            if kind is Beacon:
                self.rows.late_beacons(table, pair_row, pair_frame)
                continue
            now = np.array([st.tick for st, _ in mine], dtype=np.int64)
            for tick in np.unique(now).tolist():
                these = np.flatnonzero(now == tick)
                credited = self.rows.late_frames(table, pair_row[these], pair_frame[these], tick)
                for k in these[credited].tolist():
                    mine[k][0].counts["late-credited"] += 1

    # -- faults and checkpoints ----------------------------------------------------------

    def neighbour_gone(self, j: int) -> None:
        """Sensor j's liveliness token went (it crashed, froze or lost its router): from the
        next tick on, no sensor here sends it anything until its beacon is heard again (held
        among the receivers over its missed beacons, `LinkMemory.receivers`, it would be
        pushed a share of every pushed cell each round), and as that tick begins each sensor
        here undoes j (`StreamRows.undo`) and takes no more of the incarnation it knew: the
        tick under way keeps its receivers, and what it pushes j is taken back then."""
        if not 0 <= j < self.n:
            return
        self.rows.neighbour_gone(j)
        for st in self.states.values():
            if st.sensor != j:
                st.counts["neighbours-gone"] += 1
                st.gone.add(j)

    def killed(self, j: int, tick: int | None) -> None:
        """Sensor j is killed (a fault heard, `at_tick` `tick`; None: at once): as each
        sensor here begins that tick (or its next), j is gone to it, as when its token goes
        (`neighbour_gone`), but at a tick every part knows: a lockstep mission with kills is
        reproducible, and equals the reference (`ReferenceSimulation`)."""
        for st in self.states.values():
            if st.sensor != j:
                st.killed[j] = -1 if tick is None else tick

    def _take_kills(self, st: SensorState, tick: int) -> None:
        """The kills due as `st` begins `tick`: from it on, the sensor killed is gone."""
        due = sorted(j for j, at in st.killed.items() if at <= tick)
        if due:
            self.rows.neighbour_gone_all(np.array(due, dtype=np.int64))
        for j in due:
            del st.killed[j]
            st.gone.add(j)

    def _undo_gone(self, st: SensorState) -> None:
        """Undo the sensors gone since `st` began its last tick; a frame of the incarnation
        it knew of one is old from now on (a newer one starts afresh). One undone and heard
        of no more since (a kill heard as a fault, then its token gone) is not undone again."""
        known = self.heard_incarnation[st.row]
        for j in sorted(st.gone - st.quiet):
            self.rows.undo(st.row, j)
            known[j] += 1
            st.quiet.add(j)
            st.counts["undone"] += 1
        st.gone.clear()

    def resync(self, sensor: int, incarnation: int) -> None:
        """After a pause: drop the tick in hand and any queued, and wait for the next, as
        incarnation `incarnation` (newer): its neighbours may have undone it while its token
        was away, so it starts again from its own readings (`StreamRows.reborn`) and they,
        hearing the newer one, undo the old if they had not."""
        st = self.states[sensor]
        st.phase, st.pending = Phase.IDLE, {}
        self.rows.reborn(st.row)
        st.started = False
        self.set_incarnation(sensor, incarnation)
        st.counts["resyncs"] += 1

    def kill(self, sensor: int) -> dict[str, Any]:
        """Sensor `sensor` crashes: all it held goes. Returns what it held at its crash, for
        the books (`HostStats.crashed`)."""
        st = self.states[sensor]
        record = self.crash_record(sensor)
        self.rows.reset(st.row)
        self.heard_incarnation[st.row] = [0] * self.n
        self.states[sensor] = SensorState(sensor, st.row, self.rows.counts[st.row])
        self.set_incarnation(sensor, st.incarnation)
        return record

    def crash_record(self, sensor: int) -> dict[str, Any]:
        st, stream = self.states[sensor], self.rows.stream
        return {
            "sensor": sensor,
            "incarnation": st.incarnation,
            "tick": st.completed_tick,
            "books": {} if stream is None else stream.books(st.row) | {"saved_z": st.saved_z},
            "links": {} if stream is None else stream.link_books(st.row),
        }

    def _checkpoint_due(self, st: SensorState) -> None:
        """Every `emulator.checkpoint_every` ticks, as the sensor completes one (before the
        next begins: its content is a tick's end, whenever the host writes it), its checkpoint
        (`checkpointed`)."""
        last = -1 if st.checkpointed is None else st.checkpointed[0]
        if checkpoint_due(st.completed_tick, last, self.scenario.emulator.checkpoint_every):
            st.checkpointed = (st.completed_tick, self.checkpoint(st.sensor))

    def checkpoint(self, sensor: int) -> bytes:
        """What a restart restores (`restore`), as npz: every per-tick filter's temporal fusion
        and the streaming filter's own readings (its own only: the mass it held of others'
        is theirs again once they undo it, `agents.stream_rows`)."""
        st = self.states[sensor]
        saved = self.rows.saved(st.row)
        arrays: dict[str, FloatArray] = {
            "completed_tick": np.array([st.completed_tick]),
            # a sensor started again in a new process must come back as a newer incarnation
            "incarnation": np.array([st.incarnation]),
        }
        arrays |= {f"{name}.{part}": value for (name, part), value in saved.fusion.items()}
        if saved.own is not None:
            arrays[_STREAM_OWN] = saved.own
            st.saved_z = float(np.add.reduce(saved.own[:, 1]))
        for name, state in saved.users.items():
            arrays |= {f"{_USER}{name}.{key}": value for key, value in state.items()}
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)  # type: ignore[arg-type]
        return buffer.getvalue()

    def rejoin(self, sensor: int, tick: int, data: bytes | None) -> int | None:
        """A process started while the mission is under way (the sensor's first tick is
        `tick` > 0): the sensor comes back as an incarnation newer than any before it, the
        newest of the first tick it takes and one past the checkpoint's; with a checkpoint,
        restored. Returns the checkpoint's tick, or None without one (or with one that does
        not fit)."""
        saved, at = -1, None
        if data is not None:
            with contextlib.suppress(ValueError):
                at, saved = self._restore(sensor, data)
        self.set_incarnation(sensor, max(tick, saved + 1))
        return at

    def restore(self, sensor: int, data: bytes) -> int:
        """Take a `checkpoint` back, before the sensor's first tick; returns the tick it was
        taken at. Raises ValueError on a checkpoint of another grid, of other maps, or a
        damaged one, before anything of it is restored."""
        return self._restore(sensor, data)[0]

    def _restore(self, sensor: int, data: bytes) -> tuple[int, int]:
        """`restore`, returning the checkpoint's tick and incarnation (-1 in a checkpoint
        older than incarnations in it)."""
        st, rows = self.states[sensor], self.rows
        names = [(name, part) for name in rows.fusion for part in FUSION_PARTS]
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as saved:
                arrays = {key: np.asarray(saved[f"{key[0]}.{key[1]}"]) for key in names}
                tick = int(np.asarray(saved["completed_tick"]).ravel()[0])
                kept = saved["incarnation"] if "incarnation" in saved else np.array([-1])
                incarnation = int(np.asarray(kept).ravel()[0])
                mass = np.asarray(saved[_STREAM_OWN]) if _STREAM_OWN in saved else None
                users = {
                    k: np.array(saved[k], dtype=np.float64)
                    for k in saved.files
                    if k.startswith(_USER)
                }
        except (
            OSError, KeyError, EOFError, IndexError, TypeError, ValueError, zipfile.BadZipFile
        ) as err:  # fmt: skip
            raise ValueError(f"not a checkpoint of these maps: {err}") from None
        for (name, part), value in arrays.items():
            _check_fits(f"{name}.{part}", value, (self.n_cells,))
        if rows.stream is not None and mass is not None:
            _check_fits(_STREAM_OWN, mass, (self.n_cells, 2))
            if (mass[:, 1] < 0).any():
                raise ValueError(f"{_STREAM_OWN} holds a negative information")
        by_map: dict[str, dict[str, FloatArray]] = {}
        for name in self.scenario.consensus.user_maps:
            prefix = f"{_USER}{name}."
            by_map[name] = {k[len(prefix) :]: v for k, v in users.items() if k.startswith(prefix)}
        rows.take_saved(st.row, Saved(arrays, mass, by_map))
        if mass is not None:
            st.saved_z = float(np.add.reduce(mass[:, 1]))
        return tick, incarnation

    # -- outputs on demand ----------------------------------------------------------------

    def maps(self, sensor: int) -> dict[str, tuple[FloatArray, FloatArray]]:
        """(estimate, confidence) of every map the sensor holds; NaN where nothing is known."""
        return self.rows.maps(self.states[sensor].row)

    def map_reply(self, sensor: int) -> MapReply:
        st = self.states[sensor]
        maps = self.maps(sensor)
        names = list(self.map_names)
        est = np.vstack([maps[v][0] for v in names])
        conf = np.vstack([maps[v][1] for v in names])
        known = ~np.isnan(est)
        stream = self.rows.stream
        counts = dict(st.counts)
        late = int(self.rows.late_beacon_neighbours[st.row])
        if late:
            counts["late-beacon-neighbours"] = late
        return MapReply(
            source=f"sensor/{sensor}",
            tick=max(st.completed_tick, 0),
            variants=names,
            estimate=f64(np.where(known, est, 0.0)),
            confidence=f64(conf),
            known=f64(known),
            counts=counts,
            books={} if stream is None else stream.books(st.row),
            links={} if stream is None else stream.link_books(st.row),
        )


def _split(
    frames: list[FrameRef], tick: int, round_: int, me: int
) -> tuple[list[FrameRef], list[FrameRef]]:
    """The frames of (tick, round) of others, one per sender (a duplicate changes nothing),
    sorted by sender; and the stale ones (of another phase, or the sensor's own)."""
    wanted = _BEACON if round_ == 0 else _ROUND
    fresh: dict[int, FrameRef] = {}
    stale: list[FrameRef] = []
    for f in frames:
        if f.kind != wanted or f.round != round_ or f.tick != tick or f.sender == me:
            stale.append(f)
        elif f.sender not in fresh:
            fresh[f.sender] = f
    return [fresh[s] for s in sorted(fresh)], stale


_BEACON, _ROUND = Beacon.LAYOUT.kind, RoundFrame.LAYOUT.kind


def _empty(kind: type[Beacon] | type[RoundFrame]) -> FrameTable:
    none = np.zeros(0, dtype=np.int64)
    return FrameTable(kind.LAYOUT, none, none, none, none, none, {})


def _readings(msgs: Sequence[TickMsg]) -> Readings:
    """The readings of these ticks' messages, one sensor after another."""
    sizes = [len(m.cells) for m in msgs]
    at = np.zeros(len(msgs) + 1, dtype=np.int64)
    np.cumsum(sizes, out=at[1:])
    if not at[-1]:
        empty = np.zeros(0)
        return Readings(at, np.zeros(0, dtype=np.int64), empty, empty)
    return Readings(
        at,
        np.concatenate([m.cells for m in msgs]).astype(np.int64),
        np.concatenate([m.values for m in msgs]),
        np.concatenate([m.variances for m in msgs]),
    )


def _ints(values: list[int]) -> IntArray:
    return np.array(values, dtype=np.int64)


def _check_fits(name: str, value: NDArray[Any], shape: tuple[int, ...]) -> None:
    """Raise ValueError unless a checkpoint's array `name` is finite float64 of `shape`."""
    if value.shape != shape or value.dtype != np.float64:
        raise ValueError(f"{name} does not fit this sensor")
    if not np.isfinite(value).all():
        raise ValueError(f"{name} holds a NaN or an infinity")
