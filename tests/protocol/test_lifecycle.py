"""Parts run together on a real bus: a failure stops them all and its cause is logged."""

import asyncio
import logging

import pytest

from coopsense.protocol.lifecycle import (
    REJOIN,
    SETTLE,
    Departures,
    Link,
    Waiting,
    causes,
    run_parts,
)
from tests.conftest import OpenClient


class Failing:
    """A part whose loop fails the way a sensor host's does when an actor raises."""

    async def run(self) -> None:
        await asyncio.sleep(0)
        try:
            raise ValueError("the node's books are negative")
        except ValueError as err:
            raise RuntimeError("sensor 4 failed") from err

    def stop(self) -> None:
        pass


class Serving:
    """A part that serves until stopped."""

    def __init__(self) -> None:
        self.stopped = asyncio.Event()

    async def run(self) -> None:
        await self.stopped.wait()

    def stop(self) -> None:
        self.stopped.set()


def test_causes_names_each_exception_in_the_chain_on_one_line() -> None:
    err = RuntimeError("sensor 2 failed")
    err.__cause__ = KeyError("cell")
    assert causes(err) == "sensor 2 failed: KeyError: 'cell'"


@pytest.mark.asyncio
async def test_a_failing_part_stops_the_others_and_its_cause_is_logged(
    open_client: OpenClient, caplog: pytest.LogCaptureFixture
) -> None:
    bus = await open_client()
    serving = Serving()
    with caplog.at_level(logging.ERROR, logger="coopsense.parts"):
        code = await asyncio.wait_for(
            run_parts(bus, "tlife", [Failing(), serving], asyncio.Event()), 10
        )
    assert code == 1
    assert serving.stopped.is_set()
    first_line = caplog.records[0].getMessage()
    assert first_line == (
        "Failing failed: sensor 4 failed: ValueError: the node's books are negative"
    )


def test_a_waiting_part_says_so_every_few_seconds() -> None:
    waiting = Waiting(since=100.0, every=5.0)
    assert [t for t in (101.0, 104.9, 105.0, 106.0, 109.9, 110.2, 112.0) if waiting.due(t)] == [
        105.0,
        110.2,
    ]


def test_a_token_lost_on_a_steady_link_is_gone_once_settled() -> None:
    link = Link()
    assert not link.observe(frozenset({"r1"}), 0.0)
    assert link.since == 0.0
    assert not link.settled(5.0, 5.0 + SETTLE / 2)
    assert link.settled(5.0, 5.0 + 2 * SETTLE)


def test_a_token_lost_with_the_router_is_waited_for_until_rejoin_after_the_link_is_back() -> None:
    link = Link()
    link.observe(frozenset({"r1"}), 0.0)
    link.observe(frozenset(), 5.1)  # the router killed: its tokens went at 5.0
    assert not link.up
    assert not link.settled(5.0, 100.0)  # never while the link is down
    assert link.observe(frozenset({"r2"}), 8.0)  # the router restarted
    assert link.breaks == 1
    assert not link.settled(5.0, 8.0 + REJOIN / 2)
    assert link.settled(5.0, 8.0 + 2 * REJOIN)


def test_another_router_is_a_break_even_if_no_look_saw_the_link_down() -> None:
    link = Link()
    link.observe(frozenset({"r1"}), 0.0)
    assert link.observe(frozenset({"r2"}), 3.0)
    assert link.since == 3.0
    assert not link.observe(frozenset({"r2"}), 4.0)


def test_departures_give_only_the_tokens_that_stayed_away_once_settled() -> None:
    away = Departures()
    for who in ("sensor/0", "sensor/1", "host/0-1"):
        away.went(who, now=10.0)
    assert away.due(lambda _lost_at: False) == []  # the link is down: nobody is gone yet
    assert away.came("sensor/1")  # back with the link: it never went
    assert not away.came("sensor/1")
    assert away.due(lambda lost_at: lost_at <= 10.0) == ["host/0-1", "sensor/0"]
    assert away.due(lambda _lost_at: True) == []
