"""One sensor's map fetched from a running swarm (for `coopsense map`), the swarm's scenario
learnt from its world first (`cli.mission.attach`)."""

from __future__ import annotations

import asyncio
import contextlib

from coopsense.cli.exits import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_USAGE
from coopsense.cli.mission.attach import (
    Given,
    ScenarioMismatchError,
    has_sensors,
    settle,
    swarm_scenario,
)
from coopsense.cli.mission.snapshot import parse_map
from coopsense.protocol.bus import Bus, BusConfig, QueryError
from coopsense.protocol.keys import Keys
from coopsense.protocol.messages import MapReply
from coopsense.protocol.scenario import Scenario

_RETRY = 0.1  # seconds between queries while the sensor does not answer


class FetchError(RuntimeError):
    """The map could not be had; `code` is the exit code."""

    def __init__(self, message: str, code: int = EXIT_FAILED) -> None:
        super().__init__(message)
        self.code = code


async def fetch_map(
    config: BusConfig,
    swarm: str,
    agent: int,
    given: Given,
    timeout: float,  # noqa: ASYNC109 - the whole fetch's bound, passed to each query
    stop: asyncio.Event | None = None,
) -> tuple[Scenario, MapReply]:
    """The swarm's scenario and sensor `agent`'s MapReply, asking again until it answers well
    or `timeout` passes. A sensor the swarm does not have, or a `given` scenario that is not
    the swarm's, is refused at once (FetchError, exit 2)."""
    keys = Keys(swarm)
    key = keys.agent_map(agent)
    stop = stop or asyncio.Event()
    async with await Bus.open(config) as bus:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        try:
            scenario = settle(given, await swarm_scenario(bus, keys, timeout), swarm)
        except ScenarioMismatchError as err:
            raise FetchError(str(err), EXIT_USAGE) from None
        if not 0 <= agent < scenario.sensors.count:
            said = f"--agent {agent}: swarm {swarm} has {has_sensors(scenario)}"
            raise FetchError(said, EXIT_USAGE)
        n_cells = scenario.grid.n_cells
        refused: str | None = None
        while not stop.is_set():
            remaining = deadline - loop.time()
            if remaining <= 0:
                break
            try:
                items = await bus.get(key, timeout=remaining)
            except QueryError as err:
                items, refused = err.replies, "an error reply"
            for item in items:
                reply = parse_map(item.payload, n_cells)
                if not isinstance(reply, str):
                    return scenario, reply
                if reply == "wrong-grid":  # asking again will not change the grid
                    raise FetchError(
                        f"sensor {agent}'s map does not fit the scenario's grid of {n_cells} "
                        "cells: give the --scenario the swarm runs",
                        EXIT_USAGE,
                    )
                refused = reply
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), min(_RETRY, max(deadline - loop.time(), 0)))
    if stop.is_set():
        raise FetchError("interrupted", EXIT_INTERRUPTED)
    if refused is not None:
        raise FetchError(f"sensor {agent} answered, but not with a usable map ({refused})")
    where = ", ".join(config.connect) or "the zenoh network"
    raise FetchError(
        f"no answer from sensor {agent} of swarm {swarm!r} within {timeout:g} s on {where}"
    )
