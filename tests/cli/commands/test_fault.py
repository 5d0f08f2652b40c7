"""`coopsense fault`: a checked Fault on admin/fault, or a clear refusal and nothing sent."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from coopsense.cli.app import app
from coopsense.protocol.bus import Bus, BusConfig, Inbox, Received, Router
from coopsense.protocol.codec import decode
from coopsense.protocol.keys import Keys
from coopsense.protocol.messages import Fault
from tests.conftest import OpenClient
from tests.processes import spawn, world_final

MARKER = b"marker"  # not a Fault: what the test itself puts on admin/fault


async def marked(probe: Bus, heard: Inbox[Received], key: str) -> list[Received]:
    """Put a marker on `key` from another session and wait (bounded) for it in `heard`: the
    subscription is live at the router. What came before it, markers left out."""
    got: list[Received] = []
    async with asyncio.timeout(10):
        while not any(item.payload == MARKER for item in got):
            probe.put(key, MARKER)
            await asyncio.sleep(0.05)
            got += heard.get_nowait_all()
    return [item for item in got if item.payload != MARKER]


async def send_and_hear(args: list[str]) -> tuple[int, list[Fault]]:
    """Run the command against a real router with no swarm on it; return its exit code and
    what was heard, on a subscription shown live before the command and after it."""
    key = Keys("lab").fault
    with Router() as router:
        config = BusConfig(mode="client", connect=[router.endpoint])
        async with await Bus.open(config) as bus, await Bus.open(config) as probe:
            heard = bus.subscribe(key)
            await marked(probe, heard, key)
            cmd = ["fault", *args, "-e", router.endpoint, "--swarm", "lab"]
            result = await asyncio.to_thread(CliRunner().invoke, app, cmd)
            items = await marked(probe, heard, key)  # the command waited 3 s for answers
    if items:  # sent, and no part answered
        assert result.exit_code == 1
        assert result.stderr.startswith("coopsense: no part of swarm lab answered within 3 s")
    return result.exit_code, [decode(item.payload, Fault) for item in items]


@pytest.mark.slow
def test_a_partition_reaches_the_swarm_as_sent() -> None:
    code, heard = asyncio.run(send_and_hear(["partition", "--group", "0-9", "--group", "10-19"]))
    assert code == 1
    assert [f.groups for f in heard] == [[list(range(10)), list(range(10, 20))]]


@pytest.mark.slow
def test_a_loss_fault_carries_its_model() -> None:
    code, heard = asyncio.run(send_and_hear(["loss", "--loss-model", "bernoulli", "--loss", "0.5"]))
    assert code == 1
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


def fault(args: list[str], endpoint: str, swarm: str) -> tuple[int, list[str], str]:
    """`coopsense fault ARGS` as a user runs it: exit code, the lines it printed, its stderr."""
    done = subprocess.run(
        [sys.executable, "-m", "coopsense", "fault", *args, "-e", endpoint, "--swarm", swarm],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
        env={**os.environ, "COLUMNS": "200"},
    )
    return done.returncode, done.stdout.splitlines(), done.stderr


@pytest.mark.slow
@pytest.mark.asyncio
async def test_the_parts_that_apply_a_fault_say_so_or_why_they_refuse(
    router_endpoint: str, open_client: OpenClient, tmp_path: Path
) -> None:
    scenario = tmp_path / "s.json"
    # long enough (about 15 s here) for the faults below to come before its end
    scenario.write_text(json.dumps({"seed": 4, "ticks": 600, "sensors": {"count": 4}}))
    common = ["-e", router_endpoint, "--scenario", str(scenario), "--swarm", "acks"]
    procs = [spawn(["world", *common], tmp_path / "world.log")]
    procs += [spawn(["agents", "--ids", i, *common], tmp_path / f"{i}.log") for i in ("0-1", "2-3")]
    bus = await open_client()
    states = bus.subscribe(Keys("acks").world_state)
    try:
        async with asyncio.timeout(60):  # the mission under way
            await states.get_batch()
        code, said, _ = await asyncio.to_thread(
            fault, ["pause", "--sensors", "3", "--seconds", "0.5"], router_endpoint, "acks"
        )
        assert code == 0
        assert [line.split(" from tick")[0] for line in said] == [
            "world: logs it",
            "sensors-2-3: pauses sensors 3 for 0.5 s",
        ]
        code, said, _ = await asyncio.to_thread(
            fault, ["loss", "--loss", "0.1"], router_endpoint, "acks"
        )
        assert code == 0
        assert [line.split(" from tick")[0] for line in said] == [
            "world: logs it",
            "radio: applies it",
        ]
        code, said, _ = await asyncio.to_thread(
            fault, ["restart", "--sensors", "1"], router_endpoint, "acks"
        )
        assert code == 1  # refused by all, logged by none
        assert said == [
            "world: refused: sensors 1 are in the mission (a restart brings back a killed one)",
            "sensors-0-1: refused: sensors 1 are running (a restart brings back a killed one)",
        ]
        # no fault, however odd, brings a part down
        for args, answers in [
            (
                ["kill", "--sensors", "1"],
                ["world: takes sensors 1 out", "sensors-0-1: kills sensors 1"],
            ),
            (
                ["kill", "--sensors", "1"],
                ["world: takes sensors 1 out", "sensors-0-1: refused: sensors 1 are not running"],
            ),
            (
                ["pause", "--sensors", "1", "--seconds", "1"],
                ["world: logs it", "sensors-0-1: refused: sensors 1 are not running"],
            ),
            (
                ["restart", "--sensors", "1"],
                ["world: takes sensors 1 back", "sensors-0-1: restarts sensors 1 at once"],
            ),
        ]:
            code, said, _ = await asyncio.to_thread(fault, args, router_endpoint, "acks")
            assert [line.split(" from tick")[0] for line in said] == answers, args
        assert all(proc.poll() is None for proc in procs)
        # the swarm said its scenario (no --scenario was given): it has no sensor 12
        code, said, err = await asyncio.to_thread(
            fault, ["kill", "--sensors", "12"], router_endpoint, "acks"
        )
        assert (code, said) == (2, [])
        assert err == "coopsense: --sensors 12: swarm acks has no sensor 12; it has sensors 0-3\n"
        async with asyncio.timeout(120):  # the mission's end
            await world_final(states)
        code, said, _ = await asyncio.to_thread(fault, ["heal"], router_endpoint, "acks")
        assert code == 1
        assert said[0] == "world: refused: the mission ended at tick 600"
        code, said, err = await asyncio.to_thread(fault, ["heal"], router_endpoint, "nosuch")
        assert (code, said) == (1, [])
        assert err.startswith(
            f"coopsense: no part of swarm nosuch answered within 3 s on {router_endpoint}"
        )
    finally:
        for proc in procs:
            proc.kill()
            proc.wait(timeout=30)
