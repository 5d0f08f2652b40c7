"""One sensor, sans-IO: messages in, messages out; no zenoh, no asyncio, no clock.

A tick runs as a fixed sequence of phases, each ended by the bundle of frames the radio
delivered for it (or by a timeout, which is an empty bundle):

    IDLE --TickMsg--> BEACON --bundle(t, 0)--> ROUND 1 ... --bundle(t, L)--> IDLE
              emits Beacon         emits ControlMsg and RoundFrame(1)      fuses over time

The beacon bundle decides the tick's neighbours N_i(t) (eq 6 as the radio enforces it), the
flocking control (eq 40) and the consensus graphs; each round bundle advances every filter
that runs (`scenario.consensus.maps`) by one iteration with the frames that arrived. A frame of
another tick or round is stale: it is counted and ignored by the per-tick filters, never mixed
into the current round. A TickMsg that arrives while a tick is still running waits its turn.
The arithmetic is the reference simulation's, called on this sensor's own rows, so in lockstep
the two agree to the last bit.
"""

from __future__ import annotations

import contextlib
import io
import zipfile
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.cellgraph import local_cell_graph
from coopsense.agents.coverage import CoveragePath
from coopsense.agents.filter_loader import load_filters
from coopsense.agents.filters import PaperConsensus, RatioConsensus
from coopsense.agents.flocking import FlockingParams, flocking_control
from coopsense.agents.fusion import STREAM, TemporalFusion, scenario_maps
from coopsense.agents.link_memory import LinkMemory
from coopsense.agents.streaming import NEVER, RunningSumSensor, epoch_of
from coopsense.agents.user_filter import GuardedFilter
from coopsense.protocol.frames import Beacon, ControlMsg, RoundFrame, TickMsg, WireMessage
from coopsense.protocol.messages import MapReply, f64
from coopsense.protocol.scenario import Scenario
from coopsense.protocol.user_arrays import Section, pack, unpack

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
Frame = Beacon | RoundFrame

_LATE_BEACON_TICKS = 2  # real time: how old a late beacon may be and still place a neighbour
_FUSION_PARTS = ("weighted_num", "weighted_den", "normal_sum", "normal_count")
_STREAM_MASS = "stream.mass"  # a checkpoint's streaming mass, (cells, 2)
_USER = "user."  # a checkpoint's user filter state: user.<map name>.<its name>


class Phase(Enum):
    IDLE = "idle"
    BEACON = "beacon"
    ROUND = "round"


@dataclass
class _PaperTick:
    """What the paper filters need between a tick's rounds.

    Where each edge-entry's source row is when every neighbour's frame lists the cells of its
    beacon (as a sensor's frames do): `edge_row[e]`, the neighbour's index in the tick's
    neighbours, and `edge_pos[e]`, the row in those neighbours' frames laid end to end.
    """

    consensus: PaperConsensus
    edge_sensor: IntArray  # per edge-entry: the neighbour it comes from
    edge_cell: IntArray  # per edge-entry: the cell
    beacon_cells: list[bytes]  # per neighbour: the cells of its beacon, as bytes
    beacon_sizes: list[int]  # per neighbour: how many cells its beacon lists
    edge_row: IntArray
    edge_pos: IntArray


@dataclass
class _TickState:
    """What a tick needs between its rounds."""

    msg: TickMsg
    neighbours: IntArray  # sorted ids heard at the beacon round
    row_of: dict[int, int]  # neighbour id -> its index in `neighbours`
    degree: int
    paper: _PaperTick | None
    ratio: RatioConsensus | None


class SensorNode:
    """The state machine of sensor `sensor_id`: feed it `on_tick`, `on_bundle`, `on_timeout`."""

    def __init__(self, scenario: Scenario, sensor_id: int, incarnation: int = 0) -> None:
        self.scenario = scenario
        self.id = sensor_id
        self.incarnation = incarnation
        cons = scenario.consensus
        self.n_cells = scenario.grid.n_cells
        self.rounds = cons.iterations
        self.path = CoveragePath(scenario)
        self.params = FlockingParams.from_scenario(scenario)
        self.realtime = scenario.emulator.timing == "realtime"
        self.map_names = scenario_maps(cons)
        self.runs_paper, self.runs_ratio = cons.paper, "ratio" in cons.maps
        per_tick = [f for f in ("design1", "design2") if self.runs_paper]
        per_tick += ["ratio"] * self.runs_ratio
        self.fusion = {f: TemporalFusion(self.n_cells) for f in per_tick}
        # the streaming filter: its mass, sums and links, and whom it sends to
        self.stream = RunningSumSensor.of(scenario, sensor_id) if STREAM in cons.maps else None
        self.memory = LinkMemory(1, scenario.sensors.count, scenario.sensors.dims)
        self.receivers = np.zeros(0, dtype=np.int64)
        self.phase = Phase.IDLE
        self.tick = -1
        self.round = 0
        self.completed_tick = -1
        self.heard_tick = -1  # the newest tick heard of (run, queued or skipped)
        self.pending: dict[int, TickMsg] = {}
        self.current: _TickState | None = None
        self._msg: TickMsg | None = None
        self.counts: Counter[str] = Counter()
        # the user filters (agents.filter_api), one instance each, in the scenario's order
        self.users = [
            GuardedFilter(f, scenario, sensor_id, self.counts, name)
            for f, name in zip(load_filters(scenario), cons.user_maps, strict=True)
        ]
        self.user_links = any(user.wants_links for user in self.users)
        # (slot, filter) pairs: every user filter, those fed N_i's frames, those fed all heard
        self.slotted = list(enumerate(self.users))
        self.slotted_near = [(k, u) for k, u in self.slotted if not u.hears_in_range]
        self.slotted_in_range = [(k, u) for k, u in self.slotted if u.hears_in_range]
        self.started = False  # whether this incarnation heard of its first tick
        self.neighbours: list[int] = []
        self.incarnations: dict[int, int] = {}  # per sender: the newest incarnation heard
        self.counts["incarnation"] = incarnation  # a gauge

    # -- inputs -----------------------------------------------------------------------------

    def on_tick(self, msg: TickMsg) -> list[WireMessage]:
        """A new tick from the world: start it now, or queue it behind the running one."""
        if msg.sensor != self.id or msg.tick <= self.completed_tick or msg.tick in self.pending:
            self.counts["stale-tick"] += 1
            return []
        self._heard(msg.tick)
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
        self._heard(msg.tick)
        self._first_tick(msg.tick)
        if self.stream is not None:
            self.stream.inject(msg.cells, msg.values, msg.variances)
        for user in self.users:
            user.skip(msg.tick, msg.cells, msg.values, msg.variances)
        self.counts["skipped-ticks"] += 1

    def _heard(self, tick: int) -> None:
        """Count the ticks never heard of between the newest heard and `tick`: real time
        goes on while the router is away, and a sensor cut off from it loses those ticks
        (their readings too). The first tick of an incarnation counts none."""
        if self.heard_tick >= 0 and tick > self.heard_tick + 1:
            self.counts["missed-ticks"] += tick - self.heard_tick - 1
        self.heard_tick = max(self.heard_tick, tick)

    def _first_tick(self, tick: int) -> None:
        """The first tick this incarnation hears of: a link into it born before was not its
        own but a previous incarnation's (`RunningSumSensor.since`); the user filters are told
        (`SensorFilter.start`)."""
        if self.started:
            return
        self.started = True
        if self.stream is not None and self.stream.since == NEVER:
            self.stream.since = epoch_of(tick, 0)
        for user in self.users:
            user.start(tick)

    def on_bundle(self, tick: int, round_: int, frames: list[Frame]) -> list[WireMessage]:
        """The frames delivered for (tick, round); an empty list is a round nobody was heard."""
        self._first_tick(tick)
        current = self._current_incarnations(frames)
        if self.phase is Phase.IDLE or (tick, round_) != (self.tick, self.round):
            self.counts["stale-bundle"] += 1
            self._take_late([f for f in current if f.sender != self.id])
            return []
        fresh: dict[int, Frame] = {}
        late: list[Frame] = []
        wanted = Beacon if round_ == 0 else RoundFrame
        for f in current:
            if (
                not isinstance(f, wanted)
                or f.round != round_
                or f.tick != tick
                or f.sender == self.id
            ):
                self.counts["stale-frame"] += 1
                if f.sender != self.id:
                    late.append(f)
                continue
            fresh.setdefault(f.sender, f)  # a duplicate changes nothing
        self.counts["frames-in"] += len(fresh)
        self._take_late(late)
        heard = [fresh[s] for s in sorted(fresh)]
        if round_ == 0:
            return self._after_beacons([b for b in heard if isinstance(b, Beacon)])
        frames_in = [f for f in heard if isinstance(f, RoundFrame)]
        self._stream_round(frames_in)
        state = self.current
        assert state is not None
        return self._after_round([f for f in frames_in if f.sender in state.row_of], frames_in)

    def on_timeout(self) -> list[WireMessage]:
        """The bundle of the current phase did not come in time: go on without it."""
        if self.phase is Phase.IDLE:
            return []
        self.counts["timeouts"] += 1
        return self.on_bundle(self.tick, self.round, [])

    def _current_incarnations(self, frames: list[Frame]) -> list[Frame]:
        """Drop frames of an incarnation older than one heard from the same sender; on a
        newer one, forget the links with the old: a restarted sensor starts them afresh."""
        out = []
        for f in frames:
            known = self.incarnations.get(f.sender, 0)
            if f.incarnation < known:
                self.counts["old-incarnation"] += 1
                continue
            if f.incarnation > known:
                self.incarnations[f.sender] = f.incarnation
                if self.stream is not None:
                    self.stream.forget(f.sender)
                for user in self.users:
                    user.forget(f.sender)
            out.append(f)
        return out

    def neighbour_gone(self, j: int) -> None:
        """Sensor j's liveliness token went (it crashed, froze or lost its router): from the
        next tick on, send it nothing until its beacon is heard again. Held among the
        receivers over its missed beacons (`LinkMemory.receivers`), it would be pushed a share
        of every pushed cell each round that no one credits: stranded once its next
        incarnation's links start afresh. The tick under way keeps its receivers."""
        if j != self.id and 0 <= j < self.memory.last_heard.shape[1]:
            self.memory.gone(np.array([j], dtype=np.int64))
            self.counts["neighbours-gone"] += 1

    def checkpoint(self) -> bytes:
        """What a restart restores (`restore`), as npz: every per-tick filter's temporal fusion
        and the streaming filter's mass (a restart counts it anew rather than lose the sensor's
        share of every cell: `agents.streaming`)."""
        arrays: dict[str, FloatArray] = {
            "completed_tick": np.array([self.completed_tick]),
            # a sensor started again in a new process must come back as a newer incarnation
            "incarnation": np.array([self.incarnation]),
        }
        for name, tf in self.fusion.items():
            for part in _FUSION_PARTS:
                arrays[f"{name}.{part}"] = getattr(tf, part)
        if self.stream is not None:
            arrays[_STREAM_MASS] = self.stream.mass
        for name, user in zip(self.scenario.consensus.user_maps, self.users, strict=True):
            arrays |= {f"{_USER}{name}.{key}": value for key, value in user.state().items()}
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)  # type: ignore[arg-type]
        return buffer.getvalue()

    def rejoin(self, tick: int, data: bytes | None) -> int | None:
        """A process started while the mission is under way (its first tick is `tick` > 0):
        this sensor comes back as an incarnation newer than any before it, the newest of the
        first tick it takes and one past the checkpoint's; with a checkpoint, restored.
        Returns the checkpoint's tick, or None without one (or with one that does not fit)."""
        saved, at = -1, None
        if data is not None:
            with contextlib.suppress(ValueError):
                at, saved = self._restore(data)
        self.incarnation = max(tick, saved + 1)
        self.counts["incarnation"] = self.incarnation
        return at

    def restore(self, data: bytes) -> int:
        """Take a `checkpoint` back; returns the tick it was taken at. Raises ValueError on a
        checkpoint of another grid, of other maps, or a damaged one."""
        return self._restore(data)[0]

    def _restore(self, data: bytes) -> tuple[int, int]:
        """`restore`, returning the checkpoint's tick and incarnation (-1 in a checkpoint
        older than incarnations in it)."""
        names = [(name, part) for name in self.fusion for part in _FUSION_PARTS]
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as saved:
                arrays = {key: np.asarray(saved[f"{key[0]}.{key[1]}"]) for key in names}
                tick = int(np.asarray(saved["completed_tick"]).ravel()[0])
                kept = saved["incarnation"] if "incarnation" in saved else np.array([-1])
                incarnation = int(np.asarray(kept).ravel()[0])
                mass = np.asarray(saved[_STREAM_MASS]) if _STREAM_MASS in saved else None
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
        if self.stream is not None and mass is not None:
            _check_fits(_STREAM_MASS, mass, (self.n_cells, 2))
            if (mass[:, 1] < 0).any():
                raise ValueError(f"{_STREAM_MASS} holds a negative information")
        for (name, part), value in arrays.items():
            setattr(self.fusion[name], part, value.copy())
        if self.stream is not None and mass is not None:
            self.stream.restore(mass)
        for name, user in zip(self.scenario.consensus.user_maps, self.users, strict=True):
            prefix = f"{_USER}{name}."
            mine = {k[len(prefix) :]: v for k, v in users.items() if k.startswith(prefix)}
            if mine:
                user.restore(mine)
        return tick, incarnation

    def resync(self) -> None:
        """After a pause: drop the tick in hand and any queued, and wait for the next."""
        self.phase, self.current, self.pending = Phase.IDLE, None, {}
        self.counts["resyncs"] += 1

    # -- phases -----------------------------------------------------------------------------

    def _start(self, msg: TickMsg) -> list[WireMessage]:
        self.phase, self.tick, self.round = Phase.BEACON, msg.tick, 0
        self.current, self._msg = None, msg
        self._first_tick(msg.tick)
        if self.stream is not None:
            self.stream.inject(msg.cells, msg.values, msg.variances)
        for user in self.users:
            user.sense(msg.tick, msg.cells, msg.values, msg.variances)
        self.counts["frames-out"] += 1
        blocks: dict[str, NDArray[Any]] = {"q": msg.q, "p": msg.p}
        if self.runs_paper:  # the paper filters' graphs and weights need them
            blocks |= {"paper.cells": msg.cells, "paper.variances": msg.variances}
        if self.users:
            made = [(k, u.beacon(msg.tick)) for k, u in enumerate(self.users)]
            if parts := {k: section for k, section in made if section is not None}:
                blocks |= pack(parts)
        return [Beacon(self.id, msg.tick, blocks, incarnation=self.incarnation)]

    def _after_beacons(self, beacons: list[Beacon]) -> list[WireMessage]:
        msg = self._msg
        assert msg is not None
        nbrs = np.array([b.sender for b in beacons], dtype=np.int64)
        self.neighbours = nbrs.tolist()
        self.counts["neighbours"] = len(nbrs)  # a gauge, for `coopsense watch`
        self._note_beacons(msg.tick, beacons)
        if self.stream is not None or self.user_links:
            self._choose_receivers(msg)
        u = self._control(msg, beacons, nbrs)
        if self.users:
            self._user_beacons(msg.tick, beacons, nbrs)
        self.current = _TickState(
            msg=msg,
            neighbours=nbrs,
            row_of={s: r for r, s in enumerate(self.neighbours)},
            degree=len(nbrs),
            paper=self._paper_tick(msg, beacons, nbrs) if self.runs_paper else None,
            ratio=self._ratio_tick(msg, len(nbrs)) if self.runs_ratio else None,
        )
        self.phase, self.round = Phase.ROUND, 1
        self.counts["frames-out"] += 1
        control = ControlMsg(self.id, msg.tick, {"u": u}, incarnation=self.incarnation)
        return [control, self._round_frame()]

    def _control(self, msg: TickMsg, beacons: list[Beacon], nbrs: IntArray) -> FloatArray:
        """Eq 40 on row 0 (me) with my neighbours after me, as the reference does for row i."""
        k = len(beacons)
        q = np.array([msg.q, *[b.q for b in beacons]], dtype=np.float64).reshape(k + 1, -1)
        p = np.array([msg.p, *[b.p for b in beacons]], dtype=np.float64).reshape(k + 1, -1)
        if self.realtime:
            q, p = self._with_late_beacons(msg, nbrs, q, p)
        q_t, p_t = self.path.leader(msg.tick)
        m = len(q) - 1
        src, dst = np.arange(1, m + 1), np.zeros(m, dtype=np.int64)
        return f64(flocking_control(q, p, src, dst, q_t, p_t, self.params, n_out=1)[0])

    def _paper_tick(self, msg: TickMsg, beacons: list[Beacon], nbrs: IntArray) -> _PaperTick:
        """The paper filters' graph into my cells from my neighbours' (agents.cellgraph); each
        edge-entry's source is at `graph.pos` among my neighbours' cells laid end to end."""
        sc = self.scenario
        their_cells = [b.get("paper.cells") for b in beacons]
        graph = local_cell_graph(msg.cells, their_cells)
        if beacons:
            nbr_cells = np.concatenate(their_cells).astype(np.int64)
            nbr_vars = np.concatenate([b.get("paper.variances") for b in beacons])
        else:
            nbr_cells, nbr_vars = np.zeros(0, dtype=np.int64), np.zeros(0)
        consensus = PaperConsensus(
            msg.values, msg.variances, graph.degree, graph.dst, nbr_vars[graph.pos], sc.c1w, sc.c2w
        )
        return _PaperTick(
            consensus=consensus,
            edge_sensor=nbrs[graph.row],
            edge_cell=nbr_cells[graph.pos],
            beacon_cells=[c.tobytes() for c in their_cells],
            beacon_sizes=[len(c) for c in their_cells],
            edge_row=graph.row,
            edge_pos=graph.pos,
        )

    def _ratio_tick(self, msg: TickMsg, k: int) -> RatioConsensus:
        mass = np.zeros((1, self.n_cells, 2))
        mass[0, msg.cells] = RatioConsensus.mass(msg.values, msg.variances)
        return RatioConsensus(mass, np.zeros(k, dtype=np.int64), np.array([float(k)]))

    def _after_round(self, frames: list[RoundFrame], heard: list[RoundFrame]) -> list[WireMessage]:
        """The per-tick filters' round on the neighbours' `frames`; the user filters' on
        theirs or, if they hear all in range, on every frame `heard`."""
        st = self.current
        assert st is not None
        rows = [st.row_of[f.sender] for f in frames]  # sorted by sender; all neighbours
        if st.paper is not None:
            self._paper_round(st, st.paper, frames, rows)
        if st.ratio is not None:
            self._ratio_round(st, st.ratio, frames, rows)
        if self.users:
            self._user_round(frames, heard)
        if self.round < self.rounds:
            self.round += 1
            self.counts["frames-out"] += 1
            return [self._round_frame()]
        return self._finish()

    def _user_beacons(self, tick: int, beacons: list[Beacon], nbrs: IntArray) -> None:
        """Give each user filter its part of every neighbour's beacon, in id order, then
        N_i(t)."""
        self._hand_out(self.slotted, beacons, lambda u, m, part: u.heard_beacon(m.ident, part))
        for user in self.users:
            user.begin_tick(tick, nbrs)
            user.links(tick, self.receivers)

    def _user_round(self, frames: list[RoundFrame], heard: list[RoundFrame]) -> None:
        """Give each user filter its section of every neighbour's frame, or of every frame
        heard if it hears all in range, in id order."""

        self._hand_out(self.slotted_near, frames, _give_now)
        self._hand_out(self.slotted_in_range, heard, _give_now)
        for user in self.users:
            user.end_round(self.tick, self.round)

    def _hand_out(
        self,
        users: Sequence[tuple[int, GuardedFilter]],
        messages: Sequence[Beacon | RoundFrame],
        give: Callable[[GuardedFilter, Beacon | RoundFrame, Section], None],
    ) -> None:
        """`give` each of `users` (slot, filter) its section of every message (senders in
        id order)."""
        if not users:
            return
        for m in messages:
            sections = unpack(m.blocks)
            for slot, user in users:
                if slot in sections:
                    give(user, m, sections[slot])

    def _ratio_round(
        self, st: _TickState, ratio: RatioConsensus, frames: list[RoundFrame], rows: list[int]
    ) -> None:
        """One dense row per neighbour heard, in id order like the reference."""
        k = len(st.neighbours)
        keep: BoolArray | None = None
        if len(frames) < k:
            keep = np.zeros(k, dtype=bool)
            keep[rows] = True
        src_state = np.zeros((len(frames), self.n_cells, 2))
        for row, f in enumerate(frames):
            src_state[row, f.get("ratio.cells")] = f.get("ratio.state")
        deg_src = np.array([float(f.degree) for f in frames])
        ratio.step(keep, src_state, deg_src)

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

    def _note_beacons(self, t: int, beacons: list[Beacon]) -> None:
        if beacons:
            senders = np.array([b.sender for b in beacons], dtype=np.int64)
            q = np.array([b.q for b in beacons], dtype=np.float64)
            p = np.array([b.p for b in beacons], dtype=np.float64)
            self.memory.note_beacons(t, np.zeros_like(senders), senders, q, p)

    def _choose_receivers(self, msg: TickMsg) -> None:
        """D_i for this tick (`LinkMemory.receivers`), from the beacons heard so far."""
        sc = self.scenario
        hold, r = sc.consensus.link_hold_ticks, sc.sensors.comm_range
        me = np.array([self.id], dtype=np.int64)
        chosen = self.memory.receivers(
            msg.tick, msg.q.reshape(1, -1), me, hold, r, sc.dt, late_beacons=self.realtime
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
        if self.stream is not None:
            self.stream.receive(heard, t)

    def _take_late(self, frames: list[Frame]) -> None:
        """Frames of a phase gone by (real time only): too late for the per-tick filters, but
        their senders were heard, a beacon still tells where its sender was, and a running sum
        newer than the last one taken from its sender still carries what was missed."""
        mem = self.memory
        for f in frames:
            mem.last_heard[0, f.sender] = max(int(mem.last_heard[0, f.sender]), f.tick)
            if isinstance(f, Beacon) and f.tick > mem.beacon_tick[0, f.sender]:
                # an expected frame that came late: the link is slow, its sender not gone
                mem.last_missed[0, f.sender] = max(int(mem.last_missed[0, f.sender]), f.tick)
                one = np.array([f.sender], dtype=np.int64)
                mem.note_beacons(f.tick, np.zeros(1, dtype=np.int64), one, f.q[None], f.p[None])
        if self.stream is None and not self.users:
            return
        # each sender's frames in the order it sent them: the one that no longer names me
        # must not come before the ones that still did
        by_sender: dict[int, list[RoundFrame]] = {}
        for f in frames:
            if isinstance(f, RoundFrame):
                by_sender.setdefault(f.sender, []).append(f)
        queues = [
            sorted(fs, key=lambda f: (f.tick, f.round)) for _, fs in sorted(by_sender.items())
        ]
        for k in range(max(map(len, queues), default=0)):
            batch = [q[k] for q in queues if k < len(q)]
            if self.stream is not None:
                before = self.stream.stale
                self.stream.receive(batch, self.tick)
                self.counts["late-credited"] += len(batch) - (self.stream.stale - before)
            self._hand_out(self.slotted, batch, _give_late)

    def _paper_round(
        self, st: _TickState, pt: _PaperTick, frames: list[RoundFrame], rows: list[int]
    ) -> None:
        """Advance the paper filters with the frames heard (sorted by sender, at `rows`)."""
        if not all(
            f.get("paper.cells").tobytes() == pt.beacon_cells[r]
            for f, r in zip(frames, rows, strict=True)
        ):
            self._paper_round_by_search(pt, frames)
            return
        # every frame lists its beacon's cells: the source rows are where the beacons put them
        k = len(st.neighbours)
        if len(frames) == k:
            if k == 0:
                pt.consensus.step(None, np.zeros((0, 4)), np.zeros(0))
                return
            states = np.concatenate([f.get("paper.state") for f in frames])
            degs = np.concatenate([f.get("paper.degree") for f in frames])
            pt.consensus.step(None, states[pt.edge_pos], degs[pt.edge_pos])
            return
        heard = np.zeros(k, dtype=bool)
        heard[rows] = True
        keep = heard[pt.edge_row]
        by_row = dict(zip(rows, frames, strict=True))
        sizes = pt.beacon_sizes
        # a neighbour not heard fills its place with zeros that no kept edge-entry reads
        states = np.concatenate(
            [
                by_row[r].get("paper.state") if r in by_row else np.zeros((sizes[r], 4))
                for r in range(k)
            ]
        )
        degs = np.concatenate(
            [by_row[r].get("paper.degree") if r in by_row else np.zeros(sizes[r]) for r in range(k)]
        )
        pos = pt.edge_pos[keep]
        pt.consensus.step(keep, states[pos], degs[pos])

    def _paper_round_by_search(self, pt: _PaperTick, frames: list[RoundFrame]) -> None:
        """The general case: find each edge-entry's source row among the frames that came."""
        c = self.n_cells
        if frames:
            keys = np.concatenate(
                [f.sender * c + f.get("paper.cells").astype(np.int64) for f in frames]
            )
            rows = np.concatenate([f.get("paper.state") for f in frames])
            degs = np.concatenate([f.get("paper.degree") for f in frames])
        else:
            keys, rows, degs = np.zeros(0, np.int64), np.zeros((0, 4)), np.zeros(0)
        want = pt.edge_sensor * c + pt.edge_cell
        pos = np.minimum(np.searchsorted(keys, want), max(len(keys) - 1, 0))
        keep = (keys[pos] == want) if len(keys) else np.zeros(len(want), dtype=bool)
        pt.consensus.step(keep, rows[pos[keep]], degs[pos[keep]])

    def _finish(self) -> list[WireMessage]:
        st = self.current
        assert st is not None
        cells = st.msg.cells
        if st.paper is not None:
            (e1, w1), (e2, w2) = st.paper.consensus.results()
            self.fusion["design1"].update(cells, e1, w1)
            self.fusion["design2"].update(cells, e2, w2)
        if st.ratio is not None:
            e_r, w_r = st.ratio.results()
            has = np.flatnonzero(w_r[0] > 0)
            self.fusion["ratio"].update(has, e_r[0, has], w_r[0, has])
        for user in self.users:
            user.end_tick(self.tick)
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
        blocks: dict[str, NDArray[Any]] = {}
        if self.stream is not None:
            blocks |= self.stream.send(self.tick, self.round, self.receivers)
        if st.paper is not None:
            pc = st.paper.consensus
            blocks |= {
                "paper.cells": st.msg.cells,
                "paper.degree": pc.degree,
                "paper.state": pc.state,
            }
        if st.ratio is not None:
            b = st.ratio.state[0, :, 1]
            held = np.flatnonzero(b > 0)
            blocks |= {"ratio.cells": held, "ratio.state": st.ratio.state[0, held]}
        if self.users:
            made = [(k, u.frame(self.tick, self.round)) for k, u in enumerate(self.users)]
            blocks |= pack({k: section for k, section in made if section is not None})
        return RoundFrame(
            self.id,
            self.tick,
            blocks,
            incarnation=self.incarnation,
            round_=self.round,
            degree=min(st.degree, 0xFFFF),
        )

    # -- outputs on demand --------------------------------------------------------------------

    def maps(self) -> dict[str, tuple[FloatArray, FloatArray]]:
        """(estimate, confidence) of every map that runs; NaN where nothing is known."""
        out = {}
        for f, tf in self.fusion.items():
            out[f"{f}-weighted"] = (tf.weighted(), tf.confidence())
            out[f"{f}-normal"] = (tf.normal(), tf.normal_count.copy())
        if self.stream is not None:
            out[STREAM] = self.stream.estimate()
        for name, user in zip(self.scenario.consensus.user_maps, self.users, strict=True):
            out[name] = user.estimate()
        return {v: out[v] for v in self.map_names}

    def map_reply(self) -> MapReply:
        maps = self.maps()
        names = list(self.map_names)
        est = np.vstack([maps[v][0] for v in names])
        conf = np.vstack([maps[v][1] for v in names])
        known = ~np.isnan(est)
        stream = self.stream
        return MapReply(
            source=f"sensor/{self.id}",
            tick=max(self.completed_tick, 0),
            variants=names,
            estimate=f64(np.where(known, est, 0.0)),
            confidence=f64(conf),
            known=f64(known),
            counts=dict(self.counts),
            books={} if stream is None else stream.books(),
            links={} if stream is None else stream.link_books(),
        )


def _give_now(user: GuardedFilter, f: Beacon | RoundFrame, section: Section) -> None:
    """A user filter's section of a frame of the round under way."""
    user.receive(f.ident, section)


def _give_late(user: GuardedFilter, f: Beacon | RoundFrame, section: Section) -> None:
    """A user filter's section of a frame of another round than the one under way."""
    user.receive_late(f.ident, f.tick, f.round, section)


def _check_fits(name: str, value: NDArray[Any], shape: tuple[int, ...]) -> None:
    """Raise ValueError unless a checkpoint's array `name` is finite float64 of `shape`."""
    if value.shape != shape or value.dtype != np.float64:
        raise ValueError(f"{name} does not fit this sensor")
    if not np.isfinite(value).all():
        raise ValueError(f"{name} holds a NaN or an infinity")
