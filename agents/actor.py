"""One sensor's own presence in the swarm: its task, liveliness token, map queryable, pauses.

A sensor is an actor of its own: it holds its token (alive/sensor/<i>) while it runs, answers
for its maps on agent/<i>/map, and a pause freezes it (its token withdrawn, as a lapsed lease
would, for the pause's length). Its state machine and arithmetic live in its host's
`SensorNodes` (one row among its host's sensors, `agents.nodes`), and its traffic goes through
its host (`agents.host`), which drives its phases; the actor is told when a pause begins and
ends by the host's fault handling and tells the host back when it is over.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable

from coopsense.agents.nodes import SensorNodes
from coopsense.agents.phase_clock import PhaseClock
from coopsense.protocol.bus import Bus, IncomingQuery
from coopsense.protocol.codec import encode
from coopsense.protocol.frame_table import FrameRef
from coopsense.protocol.inbound import RejectLog
from coopsense.protocol.keys import Keys
from coopsense.protocol.lifecycle import Presence, presence


class Heard:
    """What the radio delivered to one sensor for one (tick, round), checked by its host."""

    __slots__ = ("frames", "round", "tick")

    def __init__(self, tick: int, round_: int, frames: list[FrameRef] | None = None) -> None:
        self.tick, self.round = tick, round_
        self.frames: list[FrameRef] = frames or []


class SensorActor:
    """Sensor `sensor_id` of swarm `swarm`: its state is row `sensor_id` of its host's `nodes`;
    `clock` its real-time phase clock and `rejects` what its host refused of its traffic,
    both kept by the host; `resumed(sensor)` is told when a pause is over."""

    def __init__(
        self,
        bus: Bus,
        swarm: str,
        sensor_id: int,
        nodes: SensorNodes,
        clock: PhaseClock[Heard],
        resumed: Callable[[int], None],
    ) -> None:
        self.bus = bus
        self.keys = Keys(swarm)
        self.id = sensor_id
        self.nodes = nodes
        self.clock = clock
        self.rejects = RejectLog(f"sensor {sensor_id}")
        self.resumed = resumed
        self.queries = bus.queryable(self.keys.agent_map(sensor_id))
        self.presence: Presence | None = None
        self.paused = False
        self._pauses: asyncio.Queue[float] = asyncio.Queue()
        self.stopping = False

    def pause(self, seconds: float) -> None:
        """Freeze for `seconds`, as a stopped process would: no frames, no token (the swarm
        sees this sensor gone); its host drops what comes meanwhile, then it waits for the
        next tick."""
        self.paused = True
        self._pauses.put_nowait(seconds)

    def stop(self) -> None:
        self.stopping = True
        self.queries.close()
        self._pauses.put_nowait(-1.0)

    async def run(self) -> None:
        """Serve until stopped or the task is cancelled."""
        alive = self.keys.alive("sensor", self.id)
        async with presence(self.bus, alive, self._serve_queries()) as self.presence:
            while not self.stopping:
                seconds = await self._pauses.get()
                if seconds < 0:
                    return
                await self._paused(seconds)

    async def _paused(self, seconds: float) -> None:
        if self.presence is not None:
            self.presence.withdraw()
        await asyncio.sleep(seconds)
        self.paused = False
        self.resumed(self.id)
        if self.presence is not None and not self.stopping:
            self.presence.restore()

    async def _serve_queries(self) -> None:
        query: IncomingQuery
        async for query in self.queries:
            reply = self.nodes.map_reply(self.id)
            counts = {
                **reply.counts,
                **self.clock.counts,
                **{f"rejected-{k}": v for k, v in self.rejects.counts.items()},
            }
            query.reply(encode(reply.model_copy(update={"counts": counts})))
