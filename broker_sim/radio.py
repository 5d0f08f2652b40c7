"""The radio's shell: frames in on radio/tx/*, bundles out on radio/rx/<i>.

Lockstep: a (tick, round) is delivered as soon as every sensor alive at that tick has sent its
frame, or `round_timeout` after its first frame if someone never does (counted as
"late-round"). Every live receiver gets a bundle, empty or not, so no one waits for a round
that will not come.

Real time: each frame is routed as it comes and reaches each receiver after its own delay
(`RadioModel.route`); the frames due together for one receiver and (tick, round) travel as one
bundle. Nothing waits for anyone; a frame that comes before the world's state of its tick is
held until that state comes (or its tick leaves the window).

Each frame is fully validated before it is forwarded, and a frame whose sender differs from the
sensor id in its key is dropped as impersonation.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import time
from collections import defaultdict

import numpy as np

from broker_sim.radio_model import RadioModel, bundle
from protocol.bus import Bus, InboxClosed, IncomingQuery, Received
from protocol.codec import encode
from protocol.inbound import RejectLog, accept
from protocol.keys import KeyError_, Keys
from protocol.lifecycle import presence
from protocol.messages import Beacon, Context, Fault, RadioStats, RoundFrame, WorldState
from protocol.scenario import Scenario

_POLL = 0.05


class RadioActor:
    def __init__(self, bus: Bus, scenario: Scenario, swarm: str) -> None:
        self.bus, self.scenario = bus, scenario
        self.keys = Keys(swarm)
        self.model = RadioModel(scenario)
        self.n = scenario.sensors.count
        self.ctx = Context(self.n, scenario.grid.n_cells, scenario.sensors.dims)
        self.rejects = RejectLog("radio")
        self.inbox = bus.subscribe(self.keys.tx("*"))
        bus.subscribe(self.keys.world_state, into=self.inbox)
        bus.subscribe(self.keys.fault, into=self.inbox)
        self.stats_queries = bus.queryable(self.keys.radio_stats)
        self.alive = bus.watch_liveliness(self.keys.alive("sensor", "*"))
        self.rx_pubs = [bus.publisher(self.keys.rx(i), block=True) for i in range(self.n)]
        self.first_seen: dict[tuple[int, int], float] = {}
        self.round_timeout = scenario.emulator.round_timeout
        self.realtime = scenario.emulator.timing == "realtime"
        # real time: deliveries waiting out their delay (due, order, receiver, tick, round,
        # sender, frame), and frames whose tick's state has not come yet
        self.due: list[tuple[float, int, int, int, int, int, bytes]] = []
        self.order = itertools.count()
        self.held: list[tuple[int, int, int, bytes]] = []
        self.pending_faults: list[Fault] = []

    async def run(self) -> None:
        async with presence(self.bus, self.keys.alive("radio", 0), self._serve_stats()):
            while True:
                wait = _POLL
                if self.due:
                    wait = min(wait, max(self.due[0][0] - time.monotonic(), 0.0))
                try:
                    async with asyncio.timeout(wait):  # no task per batch, unlike wait_for
                        items = await self.inbox.get_batch()
                except TimeoutError:
                    items = []
                except InboxClosed:
                    return
                for item in items:
                    self._on_item(item)
                self._on_liveliness()
                if self.realtime:
                    self._send_due()
                else:
                    self._deliver_ready()

    def stop(self) -> None:
        self.inbox.close()
        self.stats_queries.close()
        self.alive.close()

    def _on_liveliness(self) -> None:
        """A sensor whose token went (crashed, paused) is not waited for in lockstep."""
        for ev in self.alive.get_nowait_all():
            ident = ev.key.rsplit("/", 1)[-1]
            if ident.isdigit():
                (self.model.gone.discard if ev.alive else self.model.gone.add)(int(ident))

    def _on_item(self, item: Received) -> None:
        if item.key == self.keys.fault:
            fault = accept(item.payload, Fault, self.ctx, self.rejects, key=item.key)
            if fault is not None:
                self.pending_faults.append(fault)
                self._apply_due()
            return
        if item.key == self.keys.world_state:
            state = accept(item.payload, WorldState, self.ctx, self.rejects, key=item.key)
            if state is not None:
                self.model.on_state(state)
                self._apply_due()
                if self.realtime:
                    held, self.held = self.held, []
                    for waiting in held:
                        self._route(*waiting)
            return
        try:
            kind, ident = self.keys.sensor_of(item.key)
        except KeyError_ as err:
            self.rejects.reject("bad-key", str(err), item.key)
            return
        frame = accept(
            item.payload, (Beacon, RoundFrame), self.ctx, self.rejects, key=item.key, sender=ident
        )
        if not isinstance(frame, (Beacon, RoundFrame)) or kind != "tx":
            return
        round_ = frame.round if isinstance(frame, RoundFrame) else 0
        if self.realtime:
            self._route(ident, frame.tick, round_, item.payload)
            return
        self.model.on_frame(ident, frame.tick, round_, item.payload)
        self.first_seen.setdefault((frame.tick, round_), time.monotonic())

    def _apply_due(self) -> None:
        """Apply the faults whose tick has come (the world's latest state says where we are)."""
        now = max(self.model.positions, default=-1)
        due = [f for f in self.pending_faults if f.at_tick is None or f.at_tick <= now]
        self.pending_faults = [f for f in self.pending_faults if f not in due]
        for fault in due:
            self.model.apply(fault)

    def _route(self, sender: int, tick: int, round_: int, raw: bytes) -> None:
        routes = self.model.route(sender, tick, round_)
        if routes is None:
            self.held.append((sender, tick, round_, raw))
            return
        now = time.monotonic()
        for receiver, delay in routes:
            entry = (now + delay, next(self.order), receiver, tick, round_, sender, raw)
            heapq.heappush(self.due, entry)

    def _send_due(self) -> None:
        now = time.monotonic()
        ready: defaultdict[tuple[int, int, int], list[tuple[int, bytes]]] = defaultdict(list)
        while self.due and self.due[0][0] <= now:
            _, _, receiver, tick, round_, sender, raw = heapq.heappop(self.due)
            ready[(receiver, tick, round_)].append((sender, raw))
        for (receiver, tick, round_), frames in ready.items():
            self.rx_pubs[receiver].put(encode(bundle(receiver, tick, round_, frames)))

    def _deliver_ready(self) -> None:
        now = time.monotonic()
        for slot in sorted(self.model.frames):
            tick, round_ = slot
            if tick not in self.model.positions:
                continue
            late = now - self.first_seen.get(slot, now) > self.round_timeout
            if not (self.model.complete(tick, round_) or late):
                continue
            if late and not self.model.complete(tick, round_):
                self.model.counts["late-round"] += 1
            delivery = self.model.deliver(tick, round_)
            self.first_seen.pop(slot, None)
            for receiver, frames in delivery.to.items():
                self.rx_pubs[receiver].put(encode(bundle(receiver, tick, round_, frames)))

    def stats(self) -> RadioStats:
        def per_sensor(counter: dict[int, int]) -> np.ndarray:
            return np.array([counter.get(i, 0) for i in range(self.n)], dtype="<i8")

        return RadioStats(
            sent=per_sensor(self.model.sent),
            delivered=per_sensor(self.model.delivered),
            dropped=per_sensor(self.model.dropped),
            rejected=dict(self.rejects.counts + self.model.counts),
        )

    async def _serve_stats(self) -> None:
        query: IncomingQuery
        async for query in self.stats_queries:
            query.reply(encode(self.stats()))
