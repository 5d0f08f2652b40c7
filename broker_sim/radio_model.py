"""The radio medium, sans-IO: who hears whom, what is lost, and the counts.

A frame a sensor transmits at (tick, round) reaches every other live sensor within range r of
the sender's true position at that tick (the world's WorldState), unless the loss model drops
that delivery. Range and loss are decided exactly as in the reference simulation (the same
neighbour search, the same `LossModel`), so the two lose the same frames.

Two ways to use it: lockstep collects a (tick, round)'s frames and `deliver`s them at once;
real time `route`s each frame as it comes, with a delay per delivery (latency +- jitter) that
the shell waits out.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from coopsense.broker_sim.geometry import directed_edges
from coopsense.broker_sim.loss import LossModel
from coopsense.broker_sim.streams import Stream, uniform
from coopsense.protocol.messages import Fault, WorldState
from coopsense.protocol.scenario import LossSpec, Scenario

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]


@dataclass
class Delivery:
    """One (tick, round)'s deliveries: receiver -> [(sender, frame bytes)], sorted by sender."""

    tick: int
    round: int
    to: dict[int, list[tuple[int, bytes]]] = field(default_factory=dict)


@dataclass
class _TickView:
    """One tick's WorldState with the ids alive at it and, once asked for, every directed
    link within range (sender id, receiver id, distance), sorted by (receiver, sender): the
    same for all the tick's rounds, so found once."""

    state: WorldState
    ids: set[int]
    _links: tuple[IntArray, IntArray, FloatArray] | None = None

    def links(self, r: float) -> tuple[IntArray, IntArray, FloatArray]:
        if self._links is None:
            q = self.state.q
            ids = self.state.ids.astype(np.int64)
            src, dst = directed_edges(q, r)
            self._links = (ids[src], ids[dst], np.linalg.norm(q[src] - q[dst], axis=1))
        return self._links


class RadioModel:
    """Collects frames per (tick, round) and decides their deliveries."""

    def __init__(self, scenario: Scenario, *, keep_ticks: int = 4) -> None:
        self.scenario = scenario
        self.r = scenario.sensors.comm_range
        self.loss = LossModel(scenario.radio.loss, scenario.seed, self.r)
        self.positions: dict[int, WorldState] = {}
        self.frames: dict[tuple[int, int], dict[int, bytes]] = {}
        self.keep_ticks = keep_ticks
        self.delivered: Counter[int] = Counter()  # per receiver
        self.dropped: Counter[int] = Counter()  # per receiver
        self.sent: Counter[int] = Counter()  # per sender
        self.counts: Counter[str] = Counter()
        self.partition: dict[int, int] | None = None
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
        out = Delivery(tick, round_, {int(i): [] for i in self.expected(tick)})
        self.done[(tick, round_)] = out
        for old in [k for k in self.done if k[0] < tick - self.keep_ticks]:
            del self.done[old]
        if view is None or not slot:
            return out
        # the tick's links in range are found once for all its rounds
        src_id, dst_id, dist = view.links(self.r)
        if not view.ids <= slot.keys():  # someone alive did not send
            sending = np.isin(src_id, np.fromiter(slot, dtype=np.int64, count=len(slot)))
            src_id, dst_id, dist = src_id[sending], dst_id[sending], dist[sending]
        ok = self._allowed(tick, round_, src_id, dst_id, dist)
        for s, d, good in zip(src_id.tolist(), dst_id.tolist(), ok.tolist(), strict=True):
            if good:
                out.to[d].append((s, slot[s]))
                self.delivered[d] += 1
            else:
                self.dropped[d] += 1
        for frames in out.to.values():
            frames.sort(key=lambda sf: sf[0])
        for old in [k for k in self.frames if k[0] < tick - self.keep_ticks]:
            del self.frames[old]
        return out

    def _allowed(
        self, tick: int, round_: int, src: IntArray, dst: IntArray, dist: FloatArray
    ) -> NDArray[np.bool_]:
        """Which deliveries the loss model and the partition let through."""
        ok = self.loss.delivered(tick, round_, src, dst, dist)
        if self.partition is not None:
            part = self.partition
            # a sensor in no group is a group of its own
            ok &= np.array(
                [
                    part.get(a, -1 - a) == part.get(b, -1 - b)
                    for a, b in zip(src.tolist(), dst.tolist(), strict=True)
                ],
                dtype=bool,
            )
        return ok

    def route(self, sender: int, tick: int, round_: int) -> list[tuple[int, float]] | None:
        """Real time: who gets this frame, each after how many seconds; None while the world's
        state of `tick` has not come (the caller holds the frame and asks again)."""
        if not self._in_window(tick):
            return []
        view = self._view(tick)
        if view is None:
            return None
        if sender not in view.ids:
            self.counts["frame-of-no-live-sensor"] += 1
            return []
        seen = self.frames.setdefault((tick, round_), {})
        if sender in seen:
            self.counts["duplicate-frame"] += 1
            return []
        seen[sender] = b""  # remembered, not kept: a routed frame is not delivered again
        for old in [k for k in self.frames if k[0] < tick - self.keep_ticks]:
            del self.frames[old]
        self.sent[sender] += 1
        src_id, dst_id, dist = view.links(self.r)
        mine = src_id == sender
        src_id, dst_id, dist = src_id[mine], dst_id[mine], dist[mine]
        ok = self._allowed(tick, round_, src_id, dst_id, dist)
        for d, good in zip(dst_id.tolist(), ok.tolist(), strict=True):
            (self.delivered if good else self.dropped)[d] += 1
        src_ok, dst_ok = src_id[ok], dst_id[ok]
        u = uniform(self.scenario.seed, Stream.JITTER, tick, round_, src_ok, dst_ok)
        delay = np.maximum(self.latency_ms + self.jitter_ms * (2.0 * u - 1.0), 0.0) / 1000.0
        return list(zip(dst_ok.tolist(), delay.tolist(), strict=True))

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
