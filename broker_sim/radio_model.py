"""The radio medium, sans-IO: who hears whom, what is lost, and the counts.

A frame a sensor transmits at (tick, round) reaches every other live sensor within range r of
the sender's true position at that tick (the world's WorldState), unless the channel has no
room for it (`broker_sim.channel`, when the scenario bounds it) or the loss model drops that
delivery. Range, channel and loss are decided exactly as in the reference simulation (the same
neighbour search, the same `channel.carried`, the same `LossModel`), so the two lose the same
frames.

Two ways to use it: lockstep collects a (tick, round)'s frames and `deliver`s them at once;
real time `route`s each frame as it comes, with a delay per delivery (latency +- jitter) that
the shell waits out.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from coopsense.broker_sim.channel import Airtime, carried, phase_bytes
from coopsense.broker_sim.geometry import directed_edges
from coopsense.broker_sim.loss import LossModel
from coopsense.broker_sim.streams import Stream, uniform
from coopsense.protocol.frame_table import expand
from coopsense.protocol.messages import Fault, WorldState
from coopsense.protocol.scenario import LossSpec, Scenario

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]


_NONE: IntArray = np.zeros(0, dtype=np.int64)


@dataclass
class Delivery:
    """One (tick, round)'s deliveries: every live receiver (ascending), the frames sent, and
    who heard whom, as (receiver, sender) pairs sorted by receiver, then sender."""

    tick: int
    round: int
    receivers: IntArray = field(default_factory=lambda: _NONE)
    frames: dict[int, bytes] = field(default_factory=dict)  # by sender
    dst: IntArray = field(default_factory=lambda: _NONE)
    src: IntArray = field(default_factory=lambda: _NONE)

    def only(self, receiver: int) -> Delivery:
        """What this delivery gave one receiver (it is given again to one that missed it)."""
        mine = self.dst == receiver
        return Delivery(
            self.tick, self.round, np.array([receiver], dtype=np.int64), self.frames,
            self.dst[mine], self.src[mine],
        )  # fmt: skip

    @property
    def to(self) -> dict[int, list[tuple[int, bytes]]]:
        """receiver -> [(sender, frame bytes)], by sender: every live receiver, heard or not."""
        out: dict[int, list[tuple[int, bytes]]] = {int(i): [] for i in self.receivers.tolist()}
        for d, s in zip(self.dst.tolist(), self.src.tolist(), strict=True):
            out[d].append((s, self.frames[s]))
        return out


@dataclass
class _TickView:
    """One tick's WorldState with the ids alive at it and, once asked for, every directed
    link within range (sender id, receiver id, distance), sorted by (receiver, sender): the
    same for all the tick's rounds, so found once."""

    state: WorldState
    ids: set[int]
    _links: tuple[IntArray, IntArray, FloatArray] | None = None

    _by_sender: tuple[IntArray, IntArray] | None = None  # link order by sender; its runs

    def links(self, r: float) -> tuple[IntArray, IntArray, FloatArray]:
        if self._links is None:
            q = self.state.q
            ids = self.state.ids.astype(np.int64)
            src, dst = directed_edges(q, r)
            self._links = (ids[src], ids[dst], np.linalg.norm(q[src] - q[dst], axis=1))
        return self._links

    def by_sender(self, r: float, senders: IntArray) -> tuple[IntArray, IntArray, FloatArray]:
        """The links from these senders (each once, ascending), each sender's by receiver."""
        src, dst, dist = self.links(r)
        if self._by_sender is None:
            order = np.argsort(src, kind="stable")  # by sender, each's by receiver
            self._by_sender = (order, src[order])
        order, sorted_src = self._by_sender
        lo = np.searchsorted(sorted_src, senders, side="left")
        hi = np.searchsorted(sorted_src, senders, side="right")
        _, at = expand(lo, hi - lo)
        pick = order[at]
        return src[pick], dst[pick], dist[pick]


@dataclass
class Routed:
    """Real time: deliveries of frames routed together: receiver dst[k] gets sender src[k]'s
    frame after delay[k] seconds."""

    src: IntArray
    dst: IntArray
    delay: FloatArray

    @classmethod
    def none(cls) -> Routed:
        return cls(_NONE, _NONE, np.zeros(0))


class RadioModel:
    """Collects frames per (tick, round) and decides their deliveries."""

    def __init__(self, scenario: Scenario, *, keep_ticks: int = 4) -> None:
        self.scenario = scenario
        self.r = scenario.sensors.comm_range
        self.loss = LossModel(scenario.radio.loss, scenario.seed, self.r)
        self.positions: dict[int, WorldState] = {}
        self.frames: dict[tuple[int, int], dict[int, bytes]] = {}
        self.keep_ticks = keep_ticks
        n = scenario.sensors.count
        self.delivered = np.zeros(n, dtype=np.int64)  # per receiver
        self.dropped = np.zeros(n, dtype=np.int64)  # per receiver
        self.channel = np.zeros(n, dtype=np.int64)  # per receiver: lost to the channel
        self.phase_bytes = phase_bytes(scenario)
        capacity = scenario.radio.channel.capacity
        self.airtime = (
            None if self.phase_bytes is None or capacity is None
            else Airtime(self.phase_bytes, capacity)
        )  # fmt: skip
        self.sent = np.zeros(n, dtype=np.int64)  # per sender
        self.sent_bytes = np.zeros(n, dtype=np.int64)  # per sender: its frames' bytes
        self.counts: Counter[str] = Counter()
        self._partition: dict[int, int] | None = None
        self._group = np.zeros(0, dtype=np.int64)  # per sensor, its partition's group
        self.gone: set[int] = set()  # sensors whose token went: not waited for
        # the latest tick open when a sensor's token last went: it is not waited for at that
        # tick or before, even once back (a pause drops the tick in hand)
        self.gone_at: dict[int, int] = {}
        # each sender's latest (tick, round): one that has sent for a later slot dropped
        # this one (a pause too short for its token's loss to be seen) and is not waited for
        self.newest: dict[int, tuple[int, int]] = {}
        self.latency_ms = scenario.radio.latency_ms
        self.jitter_ms = scenario.radio.jitter_ms
        self._views: dict[int, _TickView] = {}
        # the (tick, round)s delivered lately: a sender that sends one again did not hear it
        self.done: dict[tuple[int, int], Delivery] = {}

    @property
    def partition(self) -> dict[int, int] | None:
        """Sensor -> its group while the swarm is partitioned (None: it is not)."""
        return self._partition

    @partition.setter
    def partition(self, groups: dict[int, int] | None) -> None:
        self._partition = groups
        n = self.scenario.sensors.count
        self._group = -1 - np.arange(n, dtype=np.int64)  # a sensor in no group: one of its own
        for i, g in (groups or {}).items():
            if 0 <= i < n:
                self._group[i] = g

    def on_state(self, state: WorldState) -> None:
        self.positions[state.tick] = state
        for old in [t for t in self.positions if t < state.tick - self.keep_ticks]:
            del self.positions[old]
        for old in [t for t in self._views if t not in self.positions]:
            del self._views[old]

    def on_presence(self, sensor: int, *, alive: bool) -> None:
        """A sensor's liveliness token came or went."""
        if alive:
            self.gone.discard(sensor)
        else:
            self.gone.add(sensor)
            self.gone_at[sensor] = max(self.positions, default=-1)

    def _view(self, tick: int) -> _TickView | None:
        """What the tick's rounds share, worked out once from its WorldState."""
        state = self.positions.get(tick)
        if state is None:
            return None
        view = self._views.get(tick)
        if view is None or view.state is not state:
            view = self._views[tick] = _TickView(state, set(state.ids.tolist()))
        return view

    def expected(self, tick: int) -> set[int]:
        view = self._view(tick)
        return set() if view is None else set(view.ids)

    def on_frame(self, sender: int, tick: int, round_: int, raw: bytes) -> Delivery | None:
        """A transmitted frame; its sender was already checked against the key it came on.

        A frame may arrive before the world's state of its tick (they travel on different
        keys), so it is held; one of a tick long gone, or of a sensor not alive at its tick,
        is counted and dropped. One of a (tick, round) delivered already comes from a sender
        that did not hear the delivery (sent while the router was away, say) and sends again
        until it does: the delivery is returned, for the sender to get its share again
        (counted as "redelivered"); else None.
        """
        again = self.done.get((tick, round_))
        if again is not None:
            self.counts["redelivered"] += 1
            return again
        known = tick in self.positions
        if known and sender not in self.expected(tick):
            self.counts["frame-of-no-live-sensor"] += 1
            return None
        if not self._in_window(tick):
            return None
        slot = self.frames.setdefault((tick, round_), {})
        if sender in slot:
            self.counts["duplicate-frame"] += 1
            return None
        slot[sender] = raw
        self.sent[sender] += 1
        self.sent_bytes[sender] += len(raw)
        self.newest[sender] = max(self.newest.get(sender, (tick, round_)), (tick, round_))
        return None

    def _in_window(self, tick: int) -> bool:
        """A frame's tick is among the last `keep_ticks` or at most two ahead (else counted)."""
        latest = max(self.positions, default=-1)
        if latest - self.keep_ticks <= tick <= latest + 2:
            return True
        self.counts["frame-out-of-window"] += 1
        return False

    def complete(self, tick: int, round_: int) -> bool:
        """Every sensor alive at the tick (not gone since, nor moved on to a later tick or
        round) has transmitted for it."""
        view = self._view(tick)
        if view is None:
            return True
        sent = self.frames.get((tick, round_), {}).keys()
        slot = (tick, round_)
        waited = {
            i
            for i in view.ids - self.gone - sent
            if self.gone_at.get(i, -1) < tick and self.newest.get(i, slot) <= slot
        }
        return not waited

    def deliver(self, tick: int, round_: int) -> Delivery:
        """Decide and forget (tick, round): the frames each live receiver gets."""
        slot = self.frames.pop((tick, round_), {})
        view = self._view(tick)
        receivers = np.array(sorted(self.expected(tick)), dtype=np.int64)
        out = Delivery(tick, round_, receivers, slot)
        self.done[(tick, round_)] = out
        for old in [k for k in self.done if k[0] < tick - self.keep_ticks]:
            del self.done[old]
        for old in [k for k in self.frames if k[0] < tick - self.keep_ticks]:
            del self.frames[old]
        if view is None or not slot:
            return out
        # the tick's links in range are found once for all its rounds
        src_id, dst_id, dist = view.links(self.r)
        if not view.ids <= slot.keys():  # someone alive did not send
            sending = np.zeros(self.scenario.sensors.count, dtype=bool)
            sending[np.fromiter(slot, dtype=np.int64, count=len(slot))] = True
            keep = sending[src_id]
            src_id, dst_id, dist = src_id[keep], dst_id[keep], dist[keep]
        heard = self._heard(src_id, dst_id)
        size = _NONE  # by sender, read only when the channel is bounded
        if self.phase_bytes is not None:
            size = np.zeros(self.scenario.sensors.count, dtype=np.int64)
            size[np.fromiter(slot, dtype=np.int64, count=len(slot))] = [
                len(raw) for raw in slot.values()
            ]
        lost = self._on_channel(tick, round_, (src_id, dst_id), heard, size, as_they_come=False)
        ok = self._lost(tick, round_, src_id, dst_id, dist, heard, lost)
        out.dst, out.src = dst_id[ok], src_id[ok]  # sorted by (receiver, sender) as found
        return out

    def _heard(self, src: IntArray, dst: IntArray) -> NDArray[np.bool_]:
        """Which deliveries in range the partition lets through (before the channel)."""
        if self.partition is None:
            return np.ones(len(src), dtype=bool)
        return np.asarray(self._group[src] == self._group[dst])

    def _on_channel(
        self,
        tick: int,
        round_: int,
        pairs: tuple[IntArray, IntArray],
        heard: NDArray[np.bool_],
        size: IntArray,
        *,
        as_they_come: bool,
    ) -> NDArray[np.bool_]:
        """Which deliveries (src, dst) of those `heard` their receiver's channel has no room
        for (frames of `size[sender]` bytes): counted, and no longer heard. In lockstep the
        phase's frames go out in their seeded order (`channel.carried`, as in the reference);
        in real time (`as_they_come`) in the order they come."""
        lost = np.zeros(len(heard), dtype=bool)
        if self.phase_bytes is None:
            return lost
        src, dst = pairs
        on_air = np.flatnonzero(heard)
        if as_they_come and self.airtime is not None:  # always there with phase_bytes
            room = self.airtime.take(tick, round_, dst[on_air], size[src[on_air]])
        else:
            seed = self.scenario.seed
            pair = (src[on_air], dst[on_air])
            room = carried(seed, tick, round_, pair, size[src[on_air]], self.phase_bytes)
        lost[on_air[~room]] = True
        heard[lost] = False
        np.add.at(self.channel, dst[lost], 1)
        return lost

    def _lost(
        self,
        tick: int,
        round_: int,
        src: IntArray,
        dst: IntArray,
        dist: FloatArray,
        heard: NDArray[np.bool_],
        channel_lost: NDArray[np.bool_],
    ) -> NDArray[np.bool_]:
        """Which deliveries get through: those `heard` (partition and channel) that the loss
        model does not drop; the rest counted as dropped, but those the channel took (counted
        already, apart). The loss model draws for every link in range, so that a channel or a
        partition changes no other link's draws (a Gilbert-Elliott chain advances per
        transmission)."""
        ok = self.loss.delivered(tick, round_, src, dst, dist) & heard
        np.add.at(self.delivered, dst[ok], 1)
        np.add.at(self.dropped, dst[~ok & ~channel_lost], 1)
        return ok

    def route(
        self, tick: int, round_: int, senders: IntArray, sizes: IntArray | None = None
    ) -> Routed | None:
        """Real time: who gets each of these senders' frames of (tick, round) (of `sizes`
        bytes, by sender; needed when the channel is bounded), each after how many seconds;
        None while the world's state of `tick` has not come (the caller holds the frames and
        asks again). A frame of a sensor not alive at its tick, or one it sent already, goes to
        no one (counted)."""
        if not self._in_window(tick):
            return Routed.none()
        view = self._view(tick)
        if view is None:
            return None
        seen = self.frames.setdefault((tick, round_), {})
        fresh, fresh_size = [], []
        for k, s in enumerate(senders.tolist()):
            if s not in view.ids:
                self.counts["frame-of-no-live-sensor"] += 1
            elif s in seen:
                self.counts["duplicate-frame"] += 1
            else:
                seen[s] = b""  # remembered, not kept: a routed frame is not delivered again
                fresh.append(s)
                fresh_size.append(0 if sizes is None else int(sizes[k]))
        for old in [k for k in self.frames if k[0] < tick - self.keep_ticks]:
            del self.frames[old]
        if self.airtime is not None:
            self.airtime.forget_before(tick - self.keep_ticks)
        if not fresh:
            return Routed.none()
        mine = np.array(fresh, dtype=np.int64)
        np.add.at(self.sent, mine, 1)
        np.add.at(self.sent_bytes, mine, fresh_size)
        src_id, dst_id, dist = view.by_sender(self.r, mine)
        heard = self._heard(src_id, dst_id)
        size = np.zeros(self.scenario.sensors.count, dtype=np.int64)
        size[mine] = fresh_size
        lost = self._on_channel(tick, round_, (src_id, dst_id), heard, size, as_they_come=True)
        ok = self._lost(tick, round_, src_id, dst_id, dist, heard, lost)
        src_ok, dst_ok = src_id[ok], dst_id[ok]
        if self.jitter_ms == 0.0:  # nothing to draw: every delivery waits the same
            delay = np.full(len(src_ok), max(self.latency_ms, 0.0) / 1000.0)
        else:
            u = uniform(self.scenario.seed, Stream.JITTER, tick, round_, src_ok, dst_ok)
            delay = np.maximum(self.latency_ms + self.jitter_ms * (2.0 * u - 1.0), 0.0) / 1000.0
        if self.airtime is not None:
            delay = delay + self.airtime.delay(size[src_ok])
        return Routed(src_ok, dst_ok, delay)

    def apply(self, fault: Fault) -> None:
        """A radio fault: a new loss model, latency, a partition or its end."""
        if fault.kind == "loss" and fault.loss is not None:
            spec = LossSpec.model_validate(fault.loss)
            self.loss = LossModel(spec, self.scenario.seed, self.r)
        elif fault.kind == "latency":
            self.latency_ms, self.jitter_ms = fault.latency_ms, fault.jitter_ms
        elif fault.kind == "partition":
            self.partition = {i: g for g, members in enumerate(fault.groups) for i in members}
        elif fault.kind == "heal":
            self.partition = None
        else:
            return
        self.counts[f"fault-{fault.kind}"] += 1
