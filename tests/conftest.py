"""Shared fixtures: a real zenoh router on loopback, and client buses connected to it.

Tests talk over real zenoh sessions (no fake bus). Each test gets its own router on a fresh
port, so tests never see each other's traffic.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Awaitable, Callable, Iterator

import pytest
import pytest_asyncio

from coopsense.protocol.bus import Bus, BusConfig, Router, free_tcp_endpoint

OpenClient = Callable[[], Awaitable[Bus]]


@pytest.fixture
def router_endpoint() -> Iterator[str]:
    """The endpoint of a router session listening on a free loopback port."""
    endpoint = free_tcp_endpoint()
    config = BusConfig(
        mode="router",
        listen=[endpoint],
        multicast_scouting=False,
        # With nothing to scout, zenoh's default 500 ms scouting delay would only slow tests.
        overrides=["scouting/delay=0"],
    )
    with Router(config):
        yield endpoint


@pytest_asyncio.fixture
async def open_client(router_endpoint: str) -> AsyncIterator[OpenClient]:
    """A factory of client buses connected to ``router_endpoint``, all closed afterwards."""
    buses: list[Bus] = []

    async def open_one() -> Bus:
        bus = await Bus.open(BusConfig(mode="client", connect=[router_endpoint]))
        buses.append(bus)
        return bus

    yield open_one
    for bus in buses:
        await bus.close()
