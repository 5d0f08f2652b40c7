"""One sensor, sans-IO: messages in, messages out; no zenoh, no asyncio, no clock.

A tick runs as a fixed sequence of phases, each ended by the bundle of frames the radio
delivered for it (or by a timeout, which is an empty bundle):

    IDLE --TickMsg--> BEACON --bundle(t, 0)--> ROUND 1 ... --bundle(t, L)--> IDLE
              emits Beacon         emits ControlMsg and RoundFrame(1)      fuses over time

The beacon bundle decides the tick's neighbours N_i(t) (eq 6 as the radio enforces it), the
flocking control (eq 40) and the consensus graphs; each round bundle advances every filter by
one iteration with the frames that arrived. A frame of another tick or round is stale: it is
counted and ignored, never mixed into the current round. A TickMsg that arrives while a tick is
still running waits its turn. The arithmetic is the reference simulation's, called on this
sensor's own rows, so in lockstep the two agree to the last bit.
"""

from __future__ import annotations

import io
import zipfile
from collections import Counter
from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from agents.cellgraph import local_cell_graph
from agents.coverage import CoveragePath
from agents.filters import PaperConsensus, RatioConsensus
from agents.flocking import FlockingParams, flocking_control
from agents.fusion import FILTERS, STREAM, VARIANTS, TemporalFusion
from agents.streaming import LinkMemory, RunningSumSensor, StreamFrame, epoch_of
from protocol.messages import (
    Beacon,
    ControlMsg,
    MapReply,
    Message,
    RoundFrame,
    TickMsg,
    f64,
    i32,
    i64,
)
from protocol.scenario import Scenario

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


_NOT_MINE = np.zeros((0, 2))  # a closed-link report for another sensor
_LATE_BEACON_TICKS = 2  # real time: how old a late beacon may be and still place a neighbour


class Phase(Enum):
    IDLE = "idle"
    BEACON = "beacon"
    ROUND = "round"


@dataclass
class _TickState:
    """What a tick needs between its rounds."""

    msg: TickMsg
    neighbours: IntArray  # sorted ids heard at the beacon round
    edge_sensor: IntArray  # per paper edge-entry: the neighbour it comes from
    edge_cell: IntArray  # per paper edge-entry: the cell
    paper: PaperConsensus
    ratio: RatioConsensus
    degree: float
    # Where each paper edge-entry's source row is when every neighbour's frame lists the cells
    # of its beacon (as a sensor's frames do): `edge_row[e]`, the neighbour's index in
    # `neighbours`, and `edge_pos[e]`, the row in those neighbours' frames laid end to end.
    row_of: dict[int, int]  # neighbour id -> its index in `neighbours`
    beacon_cells: list[bytes]  # per neighbour: the cells of its beacon, as bytes
    beacon_sizes: list[int]  # per neighbour: how many cells its beacon lists
    edge_row: IntArray
    edge_pos: IntArray


class SensorNode:
    """The state machine of sensor `sensor_id`: feed it `on_tick`, `on_bundle`, `on_timeout`."""

    def __init__(self, scenario: Scenario, sensor_id: int, incarnation: int = 0) -> None:
        self.scenario = scenario
        self.id = sensor_id
        self.incarnation = incarnation
        self.n_cells = scenario.grid.n_cells
        self.rounds = scenario.consensus.iterations
        self.path = CoveragePath(scenario)
        self.params = FlockingParams.from_scenario(scenario)
        self.fusion = {f: TemporalFusion(self.n_cells) for f in FILTERS}
        self.phase = Phase.IDLE
        self.tick = -1
        self.round = 0
        self.completed_tick = -1
        self.pending: dict[int, TickMsg] = {}
        self.current: _TickState | None = None
        self.counts: Counter[str] = Counter()
        self.neighbours: list[int] = []
        # the streaming filter (SPEC 2.8): its mass, sums and links, and whom it sends to
        self.stream = RunningSumSensor(self.n_cells)
        self.memory = LinkMemory(1, scenario.sensors.count, scenario.sensors.dims)
        self.receivers = np.zeros(0, dtype=np.int64)
        self.incarnations: dict[int, int] = {}  # per sender: the newest incarnation heard
        self.counts["incarnation"] = incarnation  # a gauge

    # -- inputs -----------------------------------------------------------------------------

    def on_tick(self, msg: TickMsg) -> list[Message]:
        """A new tick from the world: start it now, or queue it behind the running one."""
        if msg.sensor != self.id or msg.tick <= self.completed_tick or msg.tick in self.pending:
            self.counts["stale-tick"] += 1
            return []
        if self.phase is not Phase.IDLE:
            self.pending[msg.tick] = msg
            return []
        return self._start(msg)

    def skip_tick(self, msg: TickMsg) -> None:
        """Real time, when this sensor's process fell behind: a tick it will not run. Its
        readings still go into the streaming filter; the per-tick filters never see them."""
        if msg.sensor != self.id or msg.tick <= self.completed_tick:
            self.counts["stale-tick"] += 1
            return
        self.stream.inject(msg.cells.astype(np.int64), msg.values, msg.variances)
        self.counts["skipped-ticks"] += 1

    def on_bundle(self, tick: int, round_: int, frames: list[Message]) -> list[Message]:
        """The frames delivered for (tick, round); an empty list is a round nobody was heard."""
        if self.phase is Phase.IDLE or (tick, round_) != (self.tick, self.round):
            self.counts["stale-bundle"] += 1
            current = self._current_incarnations(frames)
            self._take_late([f for f in current if isinstance(f, (Beacon, RoundFrame))])
            return []
        fresh: dict[int, Beacon | RoundFrame] = {}
        late: list[Beacon | RoundFrame] = []
        for f in self._current_incarnations(frames):
            if isinstance(f, Beacon):
                ok = round_ == 0
            elif isinstance(f, RoundFrame):
                ok = f.round == round_
            else:
                ok = False
            if not ok or f.sender == self.id or f.tick != tick:  # type: ignore[attr-defined]
                self.counts["stale-frame"] += 1
                if isinstance(f, (Beacon, RoundFrame)) and f.sender != self.id:
                    late.append(f)
                continue
            assert isinstance(f, (Beacon, RoundFrame))  # ok implies it
            fresh.setdefault(f.sender, f)  # a duplicate changes nothing
        self.counts["frames-in"] += len(fresh)
        self._take_late(late)
        if round_ == 0:
            beacons = [b for b in fresh.values() if isinstance(b, Beacon)]
            return self._after_beacons(beacons)
        state = self.current
        assert state is not None
        heard = [f for f in fresh.values() if isinstance(f, RoundFrame)]
        self._stream_round(heard)
        known = set(state.neighbours.tolist())
        return self._after_round([f for f in heard if f.sender in known])

    def on_timeout(self) -> list[Message]:
        """The bundle of the current phase did not come in time: go on without it."""
        if self.phase is Phase.IDLE:
            return []
        self.counts["timeouts"] += 1
        return self.on_bundle(self.tick, self.round, [])

    def _current_incarnations(self, frames: list[Message]) -> list[Message]:
        """Drop frames of an incarnation older than one heard from the same sender; on a
        newer one, forget the links with the old: a restarted sensor starts them afresh."""
        out = []
        for f in frames:
            if not isinstance(f, (Beacon, RoundFrame)):
                out.append(f)
                continue
            known = self.incarnations.get(f.sender, 0)
            if f.incarnation < known:
                self.counts["old-incarnation"] += 1
                continue
            if f.incarnation > known:
                self.incarnations[f.sender] = f.incarnation
                self.stream.forget(f.sender)
            out.append(f)
        return out

    def checkpoint(self) -> bytes:
        """What a restart restores (`restore`): every filter's temporal fusion, as npz bytes.

        The streaming filter's mass is not in it: the neighbours hold what it had shared, and
        restoring it would count that twice; a restarted sensor's stream map refills from them.
        """
        arrays: dict[str, FloatArray] = {"completed_tick": np.array([self.completed_tick])}
        for name, tf in self.fusion.items():
            for part in ("weighted_num", "weighted_den", "normal_sum", "normal_count"):
                arrays[f"{name}.{part}"] = getattr(tf, part)
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)  # type: ignore[arg-type]
        return buffer.getvalue()

    def restore(self, data: bytes) -> int:
        """Take a `checkpoint` back; returns the tick it was taken at. Raises ValueError on a
        checkpoint of another grid or a damaged one."""
        names = [
            (name, part)
            for name in self.fusion
            for part in ("weighted_num", "weighted_den", "normal_sum", "normal_count")
        ]
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as saved:
                arrays = {key: np.asarray(saved[f"{key[0]}.{key[1]}"]) for key in names}
                tick = int(np.asarray(saved["completed_tick"]).ravel()[0])
        except (OSError, KeyError, EOFError, IndexError, ValueError, zipfile.BadZipFile) as err:
            raise ValueError(f"not a checkpoint: {err}") from None
        for (name, part), value in arrays.items():
            if value.shape != (self.n_cells,) or value.dtype != np.float64:
                raise ValueError(f"{name}.{part} does not fit this sensor")
            if not np.isfinite(value).all():
                raise ValueError(f"{name}.{part} holds a NaN or an infinity")
        for (name, part), value in arrays.items():
            setattr(self.fusion[name], part, value.copy())
        return tick

    def resync(self) -> None:
        """After a pause: drop the tick in hand and any queued, and wait for the next."""
        self.phase, self.current, self.pending = Phase.IDLE, None, {}
        self.counts["resyncs"] += 1

    def expected(self) -> set[int]:
        """Whom the current consensus round should hear from: the neighbours of the beacon
        round. The beacon round itself expects no one: it is what finds the neighbours, and
        ending it once last tick's were heard would shut out a sensor that just came in range."""
        return set(self.neighbours) if self.phase is Phase.ROUND else set()

    # -- phases -----------------------------------------------------------------------------

    def _start(self, msg: TickMsg) -> list[Message]:
        self.phase, self.tick, self.round = Phase.BEACON, msg.tick, 0
        self.current = None
        self._msg = msg
        self.stream.inject(msg.cells.astype(np.int64), msg.values, msg.variances)
        self.counts["frames-out"] += 1
        return [
            Beacon(
                sender=self.id,
                incarnation=self.incarnation,
                tick=msg.tick,
                q=msg.q,
                p=msg.p,
                cells=msg.cells,
                variances=msg.variances,
            )
        ]

    def _after_beacons(self, beacons: list[Beacon]) -> list[Message]:
        msg, sc = self._msg, self.scenario
        beacons.sort(key=lambda b: b.sender)
        nbrs = np.array([b.sender for b in beacons], dtype=np.int64)
        k = len(nbrs)
        self.neighbours = nbrs.tolist()
        self.counts["neighbours"] = k  # a gauge, for `coopsense watch`
        self._choose_receivers(msg, beacons)
        # eq 40 on row 0 (me) with my neighbours after me, as the reference does for row i
        q = np.array([msg.q, *[b.q for b in beacons]], dtype=np.float64).reshape(k + 1, -1)
        p = np.array([msg.p, *[b.p for b in beacons]], dtype=np.float64).reshape(k + 1, -1)
        if sc.emulator.timing == "realtime":
            q, p = self._with_late_beacons(msg, nbrs, q, p)
        q_t, p_t = self.path.leader(msg.tick)
        m = len(q) - 1
        src, dst = np.arange(1, m + 1), np.zeros(m, dtype=np.int64)
        u = flocking_control(q, p, src, dst, q_t, p_t, self.params, n_out=1)[0]

        # the paper filters' graph into my cells from my neighbours' (agents.cellgraph); each
        # edge-entry's source is at `graph.pos` among my neighbours' cells laid end to end
        graph = local_cell_graph(msg.cells, [b.cells for b in beacons])
        if beacons:
            nbr_cells = np.concatenate([b.cells for b in beacons]).astype(np.int64)
            nbr_vars = np.concatenate([b.variances for b in beacons])
        else:
            nbr_cells, nbr_vars = np.zeros(0, dtype=np.int64), np.zeros(0)
        paper = PaperConsensus(
            msg.values,
            msg.variances,
            graph.degree,
            graph.dst,
            nbr_vars[graph.pos],
            sc.c1w,
            sc.c2w,
        )
        mass = np.zeros((1, self.n_cells, 2))
        mass[0, msg.cells] = RatioConsensus.mass(msg.values, msg.variances)
        ratio = RatioConsensus(mass, np.zeros(k, dtype=np.int64), np.array([float(k)]))
        self.current = _TickState(
            msg=msg,
            neighbours=nbrs,
            edge_sensor=nbrs[graph.row],
            edge_cell=nbr_cells[graph.pos],
            paper=paper,
            ratio=ratio,
            degree=float(k),
            row_of={s: r for r, s in enumerate(self.neighbours)},
            beacon_cells=[b.cells.tobytes() for b in beacons],
            beacon_sizes=[len(b.cells) for b in beacons],
            edge_row=graph.row,
            edge_pos=graph.pos,
        )
        self.phase, self.round = Phase.ROUND, 1
        self.counts["frames-out"] += 1
        control = ControlMsg(sender=self.id, incarnation=self.incarnation, tick=msg.tick, u=f64(u))
        return [control, self._round_frame()]

    def _after_round(self, frames: list[RoundFrame]) -> list[Message]:
        st = self.current
        assert st is not None
        frames.sort(key=lambda f: f.sender)
        rows = [st.row_of[f.sender] for f in frames]  # every frame is a neighbour's
        self._paper_round(st, frames, rows)
        # ratio filter: one dense row per neighbour heard, in id order like the reference
        k = len(st.neighbours)
        keep_l: BoolArray | None = None
        if len(frames) < k:
            keep_l = np.zeros(k, dtype=bool)
            keep_l[rows] = True
        src_state = np.zeros((len(frames), self.n_cells, 2))
        for row, f in enumerate(frames):
            src_state[row, f.ratio_cells] = f.ratio_state
        deg_src = np.array([float(f.degree) for f in frames])
        st.ratio.step(keep_l, src_state, deg_src)
        if self.round < self.rounds:
            self.round += 1
            self.counts["frames-out"] += 1
            return [self._round_frame()]
        return self._finish()

    def _with_late_beacons(
        self, msg: TickMsg, heard: IntArray, q: FloatArray, p: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Real time: the flock also keeps the sensors whose beacon of one of the last
        _LATE_BEACON_TICKS ticks came (in time or late) but whose beacon of this tick has not,
        each dead-reckoned to now and kept if that puts it within range. Without them, a
        radio slower than the beacon phase would leave every sensor alone, and the flock
        would fall apart."""
        mem, t, sc = self.memory, msg.tick, self.scenario
        late = np.flatnonzero(mem.beacon_tick[0] >= t - _LATE_BEACON_TICKS)
        late = late[(late != self.id) & ~np.isin(late, heard)]
        if not len(late):
            return q, p
        guess = mem.guess(t, sc.dt)[0, late]
        near = np.linalg.norm(guess - msg.q, axis=1) <= sc.sensors.comm_range
        self.counts["late-beacon-neighbours"] += int(near.sum())
        return np.vstack([q, guess[near]]), np.vstack([p, mem.beacon_p[0, late[near]]])

    def _choose_receivers(self, msg: TickMsg, beacons: list[Beacon]) -> None:
        """D_i for this tick (`LinkMemory.receivers`), from the beacons just heard."""
        t, sc = msg.tick, self.scenario
        if beacons:
            senders = np.array([b.sender for b in beacons], dtype=np.int64)
            q = np.array([b.q for b in beacons], dtype=np.float64)
            p = np.array([b.p for b in beacons], dtype=np.float64)
            self.memory.note_beacons(t, np.zeros_like(senders), senders, q, p)
        hold, r = sc.consensus.link_hold_ticks, sc.sensors.comm_range
        me = np.array([self.id], dtype=np.int64)
        late = sc.emulator.timing == "realtime"
        chosen = self.memory.receivers(
            t, msg.q.reshape(1, -1), me, hold, r, sc.dt, late_beacons=late
        )[0]
        self.receivers = np.flatnonzero(chosen).astype(np.int64)
        self.counts["receivers"] = len(self.receivers)

    def _stream_round(self, heard: list[RoundFrame]) -> None:
        """Credit this round's frames (from anyone in range, not only N_i) and note who was
        heard and which of my receivers was not."""
        t = self.tick
        senders = np.array([f.sender for f in heard], dtype=np.int64)
        self.memory.last_heard[0, senders] = t
        heard_ids = set(senders.tolist())
        missing = [i for i in self.receivers.tolist() if i not in heard_ids]
        self.memory.last_missed[0, missing] = t
        self.stream.receive(self.id, {f.sender: self._stream_frame(f) for f in heard}, t)

    def _take_late(self, frames: list[Beacon | RoundFrame]) -> None:
        """Frames of a phase gone by (real time only): too late for the per-tick filters, but
        their senders were heard, a beacon still tells where its sender was, and a running sum
        newer than the last one taken from its sender still carries what was missed."""
        mem = self.memory
        for f in frames:
            mem.last_heard[0, f.sender] = max(int(mem.last_heard[0, f.sender]), f.tick)
            if isinstance(f, Beacon) and f.tick > mem.beacon_tick[0, f.sender]:
                one = np.array([f.sender], dtype=np.int64)
                mem.note_beacons(f.tick, np.zeros(1, dtype=np.int64), one, f.q[None], f.p[None])
        # each sender's frames in the order it sent them: the one that no longer names me
        # must not come before the ones that still did
        by_sender: dict[int, list[RoundFrame]] = {}
        for f in frames:
            if isinstance(f, RoundFrame):
                by_sender.setdefault(f.sender, []).append(f)
        queues = [sorted(fs, key=lambda f: (f.tick, f.round)) for fs in by_sender.values()]
        for k in range(max(map(len, queues), default=0)):
            batch = {q[k].sender: self._stream_frame(q[k]) for q in queues if k < len(q)}
            before = self.stream.stale
            self.stream.receive(self.id, batch, self.tick)
            self.counts["late-credited"] += len(batch) - (self.stream.stale - before)

    def _stream_frame(self, f: RoundFrame) -> StreamFrame:
        """The dense view `RunningSumSensor.receive` takes, with only my baseline in it."""
        c = self.n_cells
        cells = f.stream_cells.astype(np.int64)
        sigma = np.zeros((c, 2))
        sigma[cells] = f.stream_sigma
        at = np.flatnonzero(f.stream_baseline_of == self.id)
        if len(at):
            m = len(cells)
            baselines = np.zeros((1, c, 2))
            baselines[0, cells] = f.stream_baselines[at[0] * m : (at[0] + 1) * m]
            baseline_of = np.array([self.id], dtype=np.int64)
        else:
            baselines, baseline_of = np.zeros((0, c, 2)), np.zeros(0, dtype=np.int64)
        return StreamFrame(
            seq=epoch_of(f.tick, f.round),
            sigma=sigma,
            receivers=f.stream_receivers.astype(np.int64),
            epochs=f.stream_epochs.astype(np.int64),
            baseline_of=baseline_of,
            baselines=baselines,
            acks_to=f.stream_acks_to.astype(np.int64),
            acks_epoch=f.stream_acks_epoch.astype(np.int64),
            seen_from=f.stream_seen_from.astype(np.int64),
            seen_seq=f.stream_seen_seq.astype(np.int64),
            closed_to=f.stream_closed_to.astype(np.int64),
            closed_epoch=f.stream_closed_epoch.astype(np.int64),
            closed_rho=self._closed_rho(f),
            reclaimed_to=f.stream_reclaimed_to.astype(np.int64),
            reclaimed_epoch=f.stream_reclaimed_epoch.astype(np.int64),
        )

    def _closed_rho(self, f: RoundFrame) -> list[FloatArray]:
        """The frame's closed-link reports: those meant for me dense, the others empty (no
        one reads them; most frames' reports are for other sensors)."""
        out: list[FloatArray] = []
        at = 0
        sizes = f.stream_closed_sizes.tolist()
        for to, size in zip(f.stream_closed_to.tolist(), sizes, strict=True):
            rho = _NOT_MINE
            if to == self.id:
                rho = np.zeros((self.n_cells, 2))
                rho[f.stream_closed_cells[at : at + size]] = f.stream_closed_rho[at : at + size]
            out.append(rho)
            at += size
        return out

    def _paper_round(self, st: _TickState, frames: list[RoundFrame], rows: list[int]) -> None:
        """Advance the paper filters with the frames heard (sorted by sender, at `rows`)."""
        if not all(
            f.paper_cells.tobytes() == st.beacon_cells[r] for f, r in zip(frames, rows, strict=True)
        ):
            self._paper_round_by_search(st, frames)
            return
        # every frame lists its beacon's cells: the source rows are where the beacons put them
        k = len(st.neighbours)
        if len(frames) == k:
            if k == 0:
                st.paper.step(None, np.zeros((0, 4)), np.zeros(0))
                return
            states = np.concatenate([f.paper_state for f in frames])
            degs = np.concatenate([f.paper_degree for f in frames])
            st.paper.step(None, states[st.edge_pos], degs[st.edge_pos])
            return
        heard = np.zeros(k, dtype=bool)
        heard[rows] = True
        keep = heard[st.edge_row]
        by_row = dict(zip(rows, frames, strict=True))
        sizes = st.beacon_sizes
        # a neighbour not heard fills its place with zeros that no kept edge-entry reads
        states = np.concatenate(
            [by_row[r].paper_state if r in by_row else np.zeros((sizes[r], 4)) for r in range(k)]
        )
        degs = np.concatenate(
            [by_row[r].paper_degree if r in by_row else np.zeros(sizes[r]) for r in range(k)]
        )
        pos = st.edge_pos[keep]
        st.paper.step(keep, states[pos], degs[pos])

    def _paper_round_by_search(self, st: _TickState, frames: list[RoundFrame]) -> None:
        """The general case: find each edge-entry's source row among the frames that came."""
        c = self.n_cells
        if frames:
            keys = np.concatenate([f.sender * c + f.paper_cells.astype(np.int64) for f in frames])
            rows = np.concatenate([f.paper_state for f in frames])
            degs = np.concatenate([f.paper_degree for f in frames])
        else:
            keys, rows, degs = np.zeros(0, np.int64), np.zeros((0, 4)), np.zeros(0)
        want = st.edge_sensor * c + st.edge_cell
        pos = np.minimum(np.searchsorted(keys, want), max(len(keys) - 1, 0))
        keep = (keys[pos] == want) if len(keys) else np.zeros(len(want), dtype=bool)
        st.paper.step(keep, rows[pos[keep]], degs[pos[keep]])

    def _finish(self) -> list[Message]:
        st = self.current
        assert st is not None
        cells = st.msg.cells.astype(np.int64)
        (e1, w1), (e2, w2) = st.paper.results()
        self.fusion["design1"].update(cells, e1, w1)
        self.fusion["design2"].update(cells, e2, w2)
        e_r, w_r = st.ratio.results()
        has = np.flatnonzero(w_r[0] > 0)
        self.fusion["ratio"].update(has, e_r[0, has], w_r[0, has])
        self.completed_tick = self.tick
        self.phase, self.current = Phase.IDLE, None
        self.counts["ticks"] += 1
        nxt = self.pending.pop(self.tick + 1, None)
        for stale in [t for t in self.pending if t <= self.tick]:
            del self.pending[stale]
        return self._start(nxt) if nxt is not None else []

    def _round_frame(self) -> RoundFrame:
        st = self.current
        assert st is not None
        b = st.ratio.state[0, :, 1]
        held = np.flatnonzero(b > 0)
        sf = self.stream.send(self.tick, self.round, self.receivers)
        # sigma's information only grows, so every baseline is zero off sigma's cells
        cells = np.flatnonzero(sf.sigma[:, 1] > 0)
        closed_cells = [np.flatnonzero(rho[:, 1] > 0) for rho in sf.closed_rho]
        closed_rho = [rho[c] for rho, c in zip(sf.closed_rho, closed_cells, strict=True)]
        return RoundFrame(
            sender=self.id,
            incarnation=self.incarnation,
            tick=self.tick,
            round=self.round,
            degree=int(st.degree),
            paper_cells=st.msg.cells,
            paper_degree=f64(st.paper.degree),
            paper_state=f64(st.paper.state),
            ratio_cells=i32(held),
            ratio_state=f64(st.ratio.state[0, held]),
            stream_cells=i32(cells),
            stream_sigma=f64(sf.sigma[cells]),
            stream_receivers=i32(sf.receivers),
            stream_epochs=i64(sf.epochs),
            stream_baseline_of=i32(sf.baseline_of),
            stream_baselines=f64(sf.baselines[:, cells].reshape(-1, 2)),
            stream_acks_to=i32(sf.acks_to),
            stream_acks_epoch=i64(sf.acks_epoch),
            stream_seen_from=i32(sf.seen_from),
            stream_seen_seq=i64(sf.seen_seq),
            stream_closed_to=i32(sf.closed_to),
            stream_closed_epoch=i64(sf.closed_epoch),
            stream_closed_sizes=i32([len(c) for c in closed_cells]),
            stream_closed_cells=i32(np.concatenate([np.zeros(0, np.int64), *closed_cells])),
            stream_closed_rho=f64(np.concatenate([np.zeros((0, 2)), *closed_rho])),
            stream_reclaimed_to=i32(sf.reclaimed_to),
            stream_reclaimed_epoch=i64(sf.reclaimed_epoch),
        )

    # -- outputs on demand --------------------------------------------------------------------

    def maps(self) -> dict[str, tuple[FloatArray, FloatArray]]:
        """(estimate, confidence) of every variant; NaN where nothing is known."""
        out = {}
        for f in FILTERS:
            tf = self.fusion[f]
            out[f"{f}-weighted"] = (tf.weighted(), tf.confidence())
            out[f"{f}-normal"] = (tf.normal(), tf.normal_count.copy())
        out[STREAM] = self.stream.estimate()
        return out

    def map_reply(self) -> MapReply:
        maps = self.maps()
        names = [*VARIANTS, STREAM]
        est = np.vstack([maps[v][0] for v in names])
        conf = np.vstack([maps[v][1] for v in names])
        known = ~np.isnan(est)
        return MapReply(
            source=f"sensor/{self.id}",
            tick=max(self.completed_tick, 0),
            variants=names,
            estimate=f64(np.where(known, est, 0.0)),
            confidence=f64(conf),
            known=f64(known),
            counts=dict(self.counts),
            books=self.stream.books(),
            links=self.stream.link_books(),
        )
