"""A process running the world, the radio and the fusion centre (any of them) on one bus.

Ends on a Stop message, when `stop` is set, or when a part fails (the world also fails when the
swarm does not come alive in time); returns 0 after a clean stop, 1 after a failure.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable, Iterable
from typing import Literal, Protocol

from broker_sim.fusion_centre import FusionCentreActor
from broker_sim.radio import RadioActor
from broker_sim.world import WorldActor
from protocol.bus import Bus, BusConfig
from protocol.keys import Keys
from protocol.scenario import Scenario

log = logging.getLogger("coopsense.broker")


class _Part(Protocol):
    async def run(self) -> None: ...
    def stop(self) -> None: ...


BrokerRole = Literal["world", "radio", "fusion"]
_STOP_GRACE = 5.0


async def run_broker(
    config: BusConfig,
    scenario: Scenario,
    swarm: str,
    roles: Iterable[BrokerRole] = ("world", "radio", "fusion"),
    stop: asyncio.Event | None = None,
) -> int:
    stop = stop or asyncio.Event()
    async with await Bus.open(config) as bus:
        stop_inbox = bus.subscribe(Keys(swarm).stop, maxlen=16)
        makers: dict[str, Callable[[Bus, Scenario, str], _Part]] = {
            "world": WorldActor,
            "radio": RadioActor,
            "fusion": FusionCentreActor,
        }
        parts = [makers[r](bus, scenario, swarm) for r in dict.fromkeys(roles)]
        tasks = {asyncio.create_task(p.run(), name=type(p).__name__): p for p in parts}
        watchers = [asyncio.create_task(stop_inbox.get()), asyncio.create_task(stop.wait())]
        done, _ = await asyncio.wait([*tasks, *watchers], return_when=asyncio.FIRST_COMPLETED)
        failed = [t for t in done if t in tasks and t.exception() is not None]
        for t in failed:
            log.error("%s failed: %s", t.get_name(), t.exception())
        for p in parts:
            p.stop()
        for w in watchers:
            w.cancel()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(
                asyncio.gather(*tasks, *watchers, return_exceptions=True), _STOP_GRACE
            )
        return 1 if failed else 0
