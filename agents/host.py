"""A process full of sensors: one bus, many actors, one stop (see `protocol.lifecycle`)."""

from __future__ import annotations

import asyncio

from agents.actor import SensorActor
from protocol.bus import Bus, BusConfig
from protocol.lifecycle import run_parts
from protocol.scenario import Scenario


async def run_sensors(
    config: BusConfig,
    scenario: Scenario,
    swarm: str,
    ids: list[int],
    stop: asyncio.Event | None = None,
) -> int:
    """Run the sensors `ids` until stopped; 0 after a stop, 1 if an actor failed."""
    async with await Bus.open(config) as bus:
        actors = [SensorActor(bus, scenario, swarm, i) for i in ids]
        return await run_parts(bus, swarm, actors, stop or asyncio.Event())
