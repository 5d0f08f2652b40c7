"""The radio's shell: frames in on radio/tx/*, bundles out on radio/rx/<i>.

Lockstep: a (tick, round) is delivered as soon as every sensor alive at that tick has sent its
frame, or `round_timeout` after its first frame if someone never does (counted as
"late-round"). Every live receiver gets a bundle, empty or not, so no one waits for a round
that will not come. Each frame is fully validated before it is forwarded, and a frame whose
sender differs from the sensor id in its key is dropped as impersonation.
"""

from __future__ import annotations

import asyncio
import time

import numpy as np

from broker_sim.radio_model import RadioModel, bundle
from protocol.bus import Bus, InboxClosed, IncomingQuery, Received
from protocol.codec import encode
from protocol.inbound import RejectLog, accept
from protocol.keys import KeyError_, Keys
from protocol.lifecycle import presence
from protocol.messages import Beacon, Context, RadioStats, RoundFrame, WorldState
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
        self.stats_queries = bus.queryable(self.keys.radio_stats)
        self.rx_pubs = [bus.publisher(self.keys.rx(i), block=True) for i in range(self.n)]
        self.first_seen: dict[tuple[int, int], float] = {}
        self.round_timeout = scenario.emulator.round_timeout

    async def run(self) -> None:
        async with presence(self.bus, self.keys.alive("radio", 0), self._serve_stats()):
            while True:
                try:
                    async with asyncio.timeout(_POLL):  # no task per batch, unlike wait_for
                        items = await self.inbox.get_batch()
                except TimeoutError:
                    items = []
                except InboxClosed:
                    return
                for item in items:
                    self._on_item(item)
                self._deliver_ready()

    def stop(self) -> None:
        self.inbox.close()
        self.stats_queries.close()

    def _on_item(self, item: Received) -> None:
        if item.key == self.keys.world_state:
            state = accept(item.payload, WorldState, self.ctx, self.rejects, key=item.key)
            if state is not None:
                self.model.on_state(state)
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
        self.model.on_frame(ident, frame.tick, round_, item.payload)
        self.first_seen.setdefault((frame.tick, round_), time.monotonic())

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
