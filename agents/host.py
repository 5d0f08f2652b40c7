"""A process full of sensors: one bus, many actors, one stop.

Ends when a Stop message arrives on admin/stop, when `stop` is set (the CLI sets it on SIGINT or
SIGTERM), or when an actor fails; in every case all actors are stopped and the bus is closed
within a bounded time. Returns a process exit code: 0 after a stop, 1 if an actor failed.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging

from agents.actor import SensorActor
from protocol.bus import Bus, BusConfig
from protocol.keys import Keys
from protocol.scenario import Scenario

log = logging.getLogger("coopsense.agents")
_STOP_GRACE = 5.0


async def run_sensors(
    config: BusConfig,
    scenario: Scenario,
    swarm: str,
    ids: list[int],
    stop: asyncio.Event | None = None,
) -> int:
    """Run the sensors `ids` until stopped; the exit code says how it ended."""
    stop = stop or asyncio.Event()
    async with await Bus.open(config) as bus:
        stop_inbox = bus.subscribe(Keys(swarm).stop, maxlen=16)
        actors = [SensorActor(bus, scenario, swarm, i) for i in ids]
        tasks = {asyncio.create_task(a.run(), name=f"sensor-{a.id}"): a for a in actors}
        watchers = [asyncio.create_task(stop_inbox.get()), asyncio.create_task(stop.wait())]
        done, _ = await asyncio.wait([*tasks, *watchers], return_when=asyncio.FIRST_COMPLETED)
        failed = [t for t in tasks if t in done and t.exception() is not None]
        for t in failed:
            log.error("sensor %d failed: %r", tasks[t].id, t.exception())
        for a in actors:
            a.stop()
        for w in watchers:
            w.cancel()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(
                asyncio.gather(*tasks, *watchers, return_exceptions=True), _STOP_GRACE
            )
        return 1 if failed else 0
