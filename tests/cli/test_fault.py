"""`coopsense fault`: a checked Fault on admin/fault, or a clear refusal and nothing sent."""

from __future__ import annotations

import asyncio

import pytest
from typer.testing import CliRunner

from cli.app import app
from protocol.bus import Bus, BusConfig, Router
from protocol.codec import decode
from protocol.keys import Keys
from protocol.messages import Fault


async def send_and_hear(args: list[str]) -> tuple[int, list[Fault]]:
    """Run the command against a real router; return its exit code and what was heard."""
    with Router() as router:
        async with await Bus.open(BusConfig(mode="client", connect=[router.endpoint])) as bus:
            heard = bus.subscribe(Keys("lab").fault)
            await asyncio.sleep(0.2)
            cmd = ["fault", *args, "-e", router.endpoint, "--swarm", "lab"]
            result = await asyncio.to_thread(CliRunner().invoke, app, cmd)
            try:
                async with asyncio.timeout(2.0 if result.exit_code == 0 else 0.5):
                    items = await heard.get_batch()
            except TimeoutError:
                items = []
    return result.exit_code, [decode(item.payload, Fault) for item in items]


def test_a_partition_reaches_the_swarm_as_sent() -> None:
    code, heard = asyncio.run(send_and_hear(["partition", "--group", "0-9", "--group", "10-19"]))
    assert code == 0
    assert [f.groups for f in heard] == [[list(range(10)), list(range(10, 20))]]


def test_a_loss_fault_carries_its_model() -> None:
    code, heard = asyncio.run(send_and_hear(["loss", "--loss-model", "bernoulli", "--loss", "0.5"]))
    assert code == 0
    assert heard[0].loss == {"model": "bernoulli", "p": 0.5}


@pytest.mark.parametrize(
    "args",
    [
        ["kill"],  # names no sensor
        ["kill", "--sensors", "25"],  # the paper scenario has 20
        ["partition", "--group", "0-4"],  # one group is no partition
        ["partition", "--group", "0-4", "--group", "4-9"],  # sensor 4 twice
        ["loss", "--loss", "1.5"],
        ["pause", "--sensors", "4"],  # a pause of no duration
        ["pause", "--sensors", "4", "--seconds", "0"],
    ],
)
def test_a_bad_fault_is_refused_and_nothing_is_sent(args: list[str]) -> None:
    code, heard = asyncio.run(send_and_hear(args))
    assert code == 2
    assert heard == []
