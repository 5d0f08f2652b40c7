"""A process running the world, the radio and the fusion centre (any of them) on one bus.

See `protocol.lifecycle` for how it ends; the world also fails when the swarm does not come
alive in time.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Iterable, Sequence
from typing import Literal

from coopsense.broker_sim.fusion_centre import FusionCentreActor
from coopsense.broker_sim.radio import RadioActor
from coopsense.broker_sim.world import WorldActor
from coopsense.protocol.bus import Bus, BusConfig
from coopsense.protocol.lifecycle import Part, run_parts
from coopsense.protocol.scenario import Scenario

BrokerRole = Literal["world", "radio", "fusion"]
_MAKERS: dict[str, Callable[[Bus, Scenario, str], Part]] = {
    "world": WorldActor,
    "radio": RadioActor,
    "fusion": FusionCentreActor,
}


async def run_broker(
    config: BusConfig,
    scenario: Scenario,
    swarm: str,
    roles: Iterable[BrokerRole] = ("world", "radio", "fusion"),
    stop: asyncio.Event | None = None,
    beside: Iterable[Callable[[Bus, Sequence[Part]], Part]] = (),
) -> int:
    """Run the `roles` (and the parts `beside` makes, on the same bus, each told the roles'
    parts) until stopped."""
    async with await Bus.open(config.with_lease(scenario.emulator.lease)) as bus:
        parts = [_MAKERS[r](bus, scenario, swarm) for r in dict.fromkeys(roles)]
        parts += [make(bus, list(parts)) for make in beside]
        return await run_parts(bus, swarm, parts, stop or asyncio.Event())
