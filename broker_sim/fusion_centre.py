"""The fusion centre's shell: every reading in (from the world, not the radio), one map out."""

from __future__ import annotations

import numpy as np

from coopsense.broker_sim.centralized import CentralizedFusion
from coopsense.protocol.bus import Bus, InboxClosed, IncomingQuery
from coopsense.protocol.checks import Context
from coopsense.protocol.codec import encode
from coopsense.protocol.inbound import RejectLog, accept
from coopsense.protocol.keys import Keys
from coopsense.protocol.lifecycle import presence
from coopsense.protocol.messages import MapReply, ReadingsMsg, f64
from coopsense.protocol.scenario import Scenario


class FusionCentreActor:
    def __init__(self, bus: Bus, scenario: Scenario, swarm: str) -> None:
        self.bus = bus
        self.keys = Keys(swarm)
        self.centre = CentralizedFusion(scenario.grid.n_cells)
        self.ctx = Context(scenario.sensors.count, scenario.grid.n_cells, scenario.sensors.dims)
        self.rejects = RejectLog("fusion centre")
        self.readings = bus.subscribe(self.keys.fusion_readings)
        self.queries = bus.queryable(self.keys.fusion_map)
        self.last_tick = 0

    async def run(self) -> None:
        async with presence(self.bus, self.keys.alive("fusion", 0), self._serve()):
            while True:
                try:
                    items = await self.readings.get_batch()
                except InboxClosed:
                    return
                for item in items:
                    msg = accept(item.payload, ReadingsMsg, self.ctx, self.rejects, key=item.key)
                    if msg is not None:
                        self.centre.add(msg.cells.astype(np.int64), msg.values, msg.variances)
                        self.last_tick = msg.tick

    def stop(self) -> None:
        self.readings.close()
        self.queries.close()

    def map_reply(self) -> MapReply:
        est = self.centre.estimate()
        known = ~np.isnan(est)
        return MapReply(
            source="fusion",
            tick=self.last_tick,
            variants=["centralized"],
            estimate=f64([np.where(known, est, 0.0)]),
            confidence=f64([self.centre.information]),
            known=f64([known]),
        )

    async def _serve(self) -> None:
        query: IncomingQuery
        async for query in self.queries:
            query.reply(encode(self.map_reply()))
