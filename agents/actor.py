"""The asyncio shell around one `SensorNode`: bytes from Zenoh in, bytes to Zenoh out.

The actor uses only its own keys (tick/<i>, rx/<i> in; tx/<i>, control/<i> out; agent/<i>/map
and alive/sensor/<i>), so it runs unchanged in any process on any machine. What it guarantees:
every inbound message is validated at the edge and a bad one is counted, never raised; a round
whose bundle does not come within `round_timeout` goes on without it (counted in
`node.counts["timeouts"]`); outbound frames use blocking publishers, so the local transmit
queue never sheds them (Zenoh may still lose them on a broken link).
"""

from __future__ import annotations

import asyncio

from agents.node import Phase, SensorNode
from protocol.bus import Bus, Inbox, InboxClosed, IncomingQuery, Received
from protocol.codec import encode
from protocol.inbound import RejectLog, accept
from protocol.keys import KeyError_, Keys
from protocol.lifecycle import presence
from protocol.messages import Beacon, Context, ControlMsg, Message, RoundFrame, RxBundle, TickMsg
from protocol.scenario import Scenario

_IDLE_POLL = 1.0


class SensorActor:
    """Sensor `sensor_id` of swarm `swarm`, on a shared bus."""

    def __init__(
        self, bus: Bus, scenario: Scenario, swarm: str, sensor_id: int, incarnation: int = 0
    ) -> None:
        self.bus = bus
        self.keys = Keys(swarm)
        self.id = sensor_id
        self.node = SensorNode(scenario, sensor_id, incarnation)
        self.ctx = Context(scenario.sensors.count, scenario.grid.n_cells, scenario.sensors.dims)
        self.rejects = RejectLog(f"sensor {sensor_id}")
        self.round_timeout = scenario.emulator.round_timeout
        self.tx = bus.publisher(self.keys.tx(sensor_id), block=True)
        self.control = bus.publisher(self.keys.control(sensor_id), block=True)
        self.inbox: Inbox[Received] = bus.subscribe(self.keys.tick(sensor_id))
        bus.subscribe(self.keys.rx(sensor_id), into=self.inbox)
        self.queries = bus.queryable(self.keys.agent_map(sensor_id))

    async def run(self) -> None:
        """Serve until the inbox is closed (by `stop`) or the task is cancelled."""
        async with presence(self.bus, self.keys.alive("sensor", self.id), self._serve_queries()):
            await self._loop()

    def stop(self) -> None:
        self.inbox.close()
        self.queries.close()

    async def _loop(self) -> None:
        while True:
            waiting = self.node.phase is not Phase.IDLE
            try:
                # asyncio.timeout, not wait_for: no task per message (get_batch is cancel-safe)
                async with asyncio.timeout(self.round_timeout if waiting else _IDLE_POLL):
                    items = await self.inbox.get_batch()
            except TimeoutError:
                if waiting:
                    self._send(self.node.on_timeout())
                continue
            except InboxClosed:
                return
            for item in items:
                self._send(self._handle(item))

    def _handle(self, item: Received) -> list[Message]:
        try:
            kind, ident = self.keys.sensor_of(item.key)
        except KeyError_ as err:
            self.rejects.reject("bad-key", str(err), item.key)
            return []
        if ident != self.id:
            self.rejects.reject("not-mine", f"key of sensor {ident}", item.key)
            return []
        return self._on_tick(item) if kind == "tick" else self._on_bundle(item)

    def _on_tick(self, item: Received) -> list[Message]:
        tick = accept(item.payload, TickMsg, self.ctx, self.rejects, key=item.key)
        if tick is None:
            return []
        if tick.sensor != self.id:
            self.rejects.reject("impersonation", f"tick for sensor {tick.sensor}", item.key)
            return []
        return self.node.on_tick(tick)

    def _on_bundle(self, item: Received) -> list[Message]:
        bundle = accept(item.payload, RxBundle, self.ctx, self.rejects, key=item.key)
        if bundle is None:
            return []
        if bundle.receiver != self.id:
            self.rejects.reject("impersonation", f"bundle for {bundle.receiver}", item.key)
            return []
        frames: list[Message] = []
        for sender, raw in bundle.split():
            frame = accept(
                raw, (Beacon, RoundFrame), self.ctx, self.rejects, key=item.key, sender=sender
            )
            if frame is not None:
                frames.append(frame)
        return self.node.on_bundle(bundle.tick, bundle.round, frames)

    def _send(self, messages: list[Message]) -> None:
        for msg in messages:
            (self.control if isinstance(msg, ControlMsg) else self.tx).put(encode(msg))

    async def _serve_queries(self) -> None:
        query: IncomingQuery
        async for query in self.queries:
            reply = self.node.map_reply()
            counts = {
                **reply.counts,
                **{f"rejected-{k}": v for k, v in self.rejects.counts.items()},
            }
            query.reply(encode(reply.model_copy(update={"counts": counts})))
