"""The parts started by hand, as real processes on a real router: a world that writes the
mission's outputs at its end."""

import asyncio
import contextlib
import json
import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from coopsense.protocol.bus import Bus, BusConfig, Inbox, LivelinessEvent
from coopsense.protocol.codec import decode, encode
from coopsense.protocol.keys import ROOT, Keys
from coopsense.protocol.messages import MapReply, Stop, WorldState
from tests.conftest import OpenClient
from tests.processes import log_line, spawn, token_event, wait_for_json, world_at, world_final

pytestmark = pytest.mark.slow

SMALL = {"seed": 3, "ticks": 30, "sensors": {"count": 4}}


def test_world_out_writes_the_summary_metrics_and_figures_at_the_end(
    router_endpoint: str, tmp_path: Path
) -> None:
    scenario = tmp_path / "small.json"
    scenario.write_text(json.dumps(SMALL))
    out = tmp_path / "out"
    common = ["-e", router_endpoint, "--scenario", str(scenario), "--swarm", "byhand"]
    world = spawn(["world", *common, "--out", str(out)], tmp_path / "world.log")
    batches = [
        spawn(["agents", "--ids", ids, *common], tmp_path / f"agents-{k}.log")
        for k, ids in enumerate(["0-1", "2-3"])
    ]
    try:
        saved = wait_for_json(out / "metrics.json", 120)
        assert saved["scenario"]["sensors"] == 4  # type: ignore[index]
        assert saved["scenario"]["ticks"] == 30  # type: ignore[index]
        assert "stream" in saved["variants"]  # type: ignore[operator]
        assert saved["faults"] == []
        assert saved["radio"]["frames_delivered"] > 0  # type: ignore[index]
        figures = saved["figures"]
        assert isinstance(figures, list)
        assert figures
        for name in figures:
            assert (out / name).read_bytes()[:4] == b"\x89PNG"
        assert (out / "maps.npz").stat().st_size > 0
    finally:
        for proc in [world, *batches]:
            proc.send_signal(signal.SIGINT)
        for proc in [world, *batches]:
            proc.wait(timeout=30)
    summary = (tmp_path / "world.log").read_text()
    assert "Map error" in summary  # the same summary table as `coopsense run`


async def seen(inbox: Inbox[LivelinessEvent], key: str, *, alive: bool) -> None:
    await asyncio.wait_for(token_event(inbox, key, alive=alive), 30)


async def exit_of(proc: subprocess.Popen[bytes]) -> int:
    return await asyncio.to_thread(proc.wait, 30)


@pytest.mark.asyncio
async def test_ids_a_live_batch_runs_are_refused_until_it_is_gone(
    router_endpoint: str, open_client: OpenClient, tmp_path: Path
) -> None:
    keys = Keys("claims")
    bus = await open_client()
    hosts = bus.watch_liveliness(keys.alive("host", "*"))
    common = ["-e", router_endpoint, "--swarm", "claims"]
    first = spawn(["agents", "--ids", "0-2", *common], tmp_path / "first.log")
    procs = [first]
    try:
        await seen(hosts, keys.alive("host", "0-2"), alive=True)
        second = spawn(["agents", "--ids", "0-5", *common], tmp_path / "second.log")
        procs.append(second)
        assert await exit_of(second) == 2
        said = (tmp_path / "second.log").read_text().strip().splitlines()
        assert said[-1].startswith(
            "coopsense: --ids 0-5: sensors 0-2 are run by another batch of this swarm (ids 0-2"
        )
        assert first.poll() is None  # the first runs on
        first.kill()  # a crash: its claim lapses with its session
        await seen(hosts, keys.alive("host", "0-2"), alive=False)
        again = spawn(["agents", "--ids", "0-2", *common], tmp_path / "again.log")
        procs.append(again)
        await seen(hosts, keys.alive("host", "0-2"), alive=True)  # it took them back
        assert again.poll() is None
    finally:
        for proc in procs:
            proc.kill()
            proc.wait(timeout=30)


@pytest.mark.asyncio
async def test_of_two_batches_started_together_on_shared_ids_exactly_one_runs(
    router_endpoint: str, open_client: OpenClient, tmp_path: Path
) -> None:
    keys = Keys("together")
    bus = await open_client()
    hosts = bus.watch_liveliness(keys.alive("host", "*"))
    common = ["-e", router_endpoint, "--swarm", "together"]
    procs = {
        ids: spawn(["agents", "--ids", ids, *common], tmp_path / f"{ids}.log")
        for ids in ("3-6", "5-8")
    }
    exits: list[asyncio.Task[int]] = []
    try:
        exits = [asyncio.create_task(exit_of(p)) for p in procs.values()]
        await asyncio.wait(exits, timeout=30, return_when=asyncio.FIRST_COMPLETED)
        lost = [ids for ids, p in procs.items() if p.poll() is not None]
        assert len(lost) == 1
        assert procs[lost[0]].returncode == 2
        (won,) = set(procs) - set(lost)
        await seen(hosts, keys.alive("host", won), alive=True)
        assert procs[won].poll() is None
    finally:
        for proc in procs.values():
            proc.kill()
        for task in exits:
            with contextlib.suppress(Exception):
                await task
        for proc in procs.values():
            proc.kill()
            proc.wait(timeout=30)


def test_parts_that_wait_say_for_what_naming_the_swarm_and_the_endpoint(
    router_endpoint: str, tmp_path: Path
) -> None:
    scenario = tmp_path / "small.json"
    scenario.write_text(json.dumps({**SMALL, "emulator": {"start_timeout": 8}}))
    common = ["-e", router_endpoint, "--scenario", str(scenario)]
    world = spawn(["world", *common, "--swarm", "alone"], tmp_path / "world.log")
    batch = spawn(["agents", "--ids", "0-1", *common, "--swarm", "other"], tmp_path / "b.log")
    try:
        said = log_line(tmp_path / "b.log", "no tick from the world after", 20)
        assert f"sensors 0-1 of swarm other on {router_endpoint}: no tick" in said
        said = log_line(tmp_path / "world.log", "waiting for", 20)
        assert f"swarm alone on {router_endpoint}: waiting for sensors 0-3, a batch" in said
        assert world.wait(timeout=30) == 1  # its start timeout
        said = log_line(tmp_path / "world.log", "start timeout (emulator.start_timeout)", 5)
        assert "Traceback" not in (tmp_path / "world.log").read_text()
        assert batch.poll() is None  # still waiting, and saying so
    finally:
        for proc in (world, batch):
            proc.kill()
            proc.wait(timeout=30)


@pytest.mark.asyncio
async def test_a_batch_killed_mid_mission_and_started_again_rejoins_from_its_checkpoints(
    router_endpoint: str, open_client: OpenClient, tmp_path: Path
) -> None:
    scenario = tmp_path / "s.json"
    mission = {
        "seed": 6,
        "ticks": 400,
        "sensors": {"count": 4},
        "consensus": {"maps": "stream,ratio"},
        "emulator": {"checkpoint_every": 10},
    }
    scenario.write_text(json.dumps(mission))
    keys = Keys("crash")
    common = ["-e", router_endpoint, "--scenario", str(scenario), "--swarm", "crash"]
    saved = tmp_path / "checkpoints"
    batch = ["agents", "--ids", "2-3", *common, "--checkpoint-dir", str(saved)]
    out = tmp_path / "out"
    procs = [spawn(["world", *common, "--out", str(out)], tmp_path / "world.log")]
    procs.append(spawn(["agents", "--ids", "0-1", *common], tmp_path / "0-1.log"))
    crashing = spawn(batch, tmp_path / "2-3.log")
    procs.append(crashing)
    bus = await open_client()
    states = bus.subscribe(keys.world_state)
    alive = bus.watch_liveliness(keys.alive("sensor", "*"))
    try:
        async with asyncio.timeout(60):  # well under way, with checkpoints written
            await world_at(states, 60)
        crashing.kill()  # SIGKILL: no goodbye
        await seen(alive, keys.alive("sensor", 2), alive=False)
        with np.load(saved / "sensor-2.npz") as before:
            saved_tick = int(before["completed_tick"][0])
            saved_weight = float(before["ratio.weighted_den"].sum())
        procs.append(spawn(batch, tmp_path / "again.log"))
        await seen(alive, keys.alive("sensor", 2), alive=True)
        result = wait_for_json(out / "metrics.json", 120)  # the mission went on to its end
        reply = decode((await bus.get(keys.agent_map(2), timeout=5))[0].payload, MapReply)
    finally:
        for proc in procs:
            proc.kill()
            proc.wait(timeout=30)
    faults = result["faults"]
    assert isinstance(faults, list)
    gone = [f["tick"] for f in faults if f["kind"] == "gone" and f["sensors"] == [2]]
    back = [f["tick"] for f in faults if f["kind"] == "back" and f["sensors"] == [2]]
    assert len(gone) == 1
    assert len(back) == 1
    assert back[0] > gone[0] >= 60
    assert result["scenario"]["ticks"] == 400  # type: ignore[index]
    # a newer incarnation than any before it: the tick it came back at
    assert reply.counts["incarnation"] >= back[0] > saved_tick
    # its ratio map's weights (eq 28: a running sum) went on from the checkpoint's
    k = reply.variants.index("ratio-weighted")
    assert float(reply.confidence[k].sum()) > saved_weight
    said = log_line(tmp_path / "again.log", "sensor 2 rejoins the mission", 5)
    assert f"its checkpoint of tick {saved_tick} restored" in said


@pytest.mark.asyncio
async def test_batches_end_when_the_world_goes_with_1_mid_mission_and_0_after_it(
    router_endpoint: str, open_client: OpenClient, tmp_path: Path
) -> None:
    scenario = tmp_path / "s.json"
    scenario.write_text(json.dumps({"seed": 9, "ticks": 600, "sensors": {"count": 4}}))
    keys = Keys("worldless")
    common = ["-e", router_endpoint, "--scenario", str(scenario), "--swarm", "worldless"]
    world = spawn(["world", *common], tmp_path / "world.log")
    batches = [
        spawn(["agents", "--ids", ids, *common], tmp_path / f"{ids}.log") for ids in ("0-1", "2-3")
    ]
    bus = await open_client()
    states = bus.subscribe(keys.world_state)
    try:
        async with asyncio.timeout(60):
            await world_at(states, 30)
        world.kill()
        codes = await asyncio.gather(*(exit_of(b) for b in batches))
    finally:
        for proc in [world, *batches]:
            proc.kill()
            proc.wait(timeout=30)
    assert codes == [1, 1]
    for ids in ("0-1", "2-3"):
        said = log_line(tmp_path / f"{ids}.log", "went away with the mission under way", 5)
        assert f"the world of swarm worldless on {router_endpoint} went away" in said
        assert said.startswith("coopsense: SensorHost failed: ")  # every error is one line


@pytest.mark.asyncio
async def test_batches_end_with_0_when_the_world_is_stopped_after_the_mission(
    router_endpoint: str, open_client: OpenClient, tmp_path: Path
) -> None:
    scenario = tmp_path / "s.json"
    scenario.write_text(json.dumps({"seed": 9, "ticks": 30, "sensors": {"count": 4}}))
    keys = Keys("over")
    common = ["-e", router_endpoint, "--scenario", str(scenario), "--swarm", "over"]
    bus = await open_client()
    states = bus.subscribe(keys.world_state)
    world = spawn(["world", *common], tmp_path / "world.log")
    batch = spawn(["agents", "--ids", "0-3", *common], tmp_path / "batch.log")
    try:
        async with asyncio.timeout(60):
            await world_final(states)
        world.send_signal(signal.SIGINT)  # the user stops the world after the mission
        code = await exit_of(batch)
    finally:
        for proc in (world, batch):
            proc.kill()
            proc.wait(timeout=30)
    assert code == 0
    log_line(tmp_path / "batch.log", "the world went away after the mission's end", 5)
    # a world without --out says what its mission does, and when it is over
    said = (tmp_path / "world.log").read_text().splitlines()
    notices = [line for line in said if line.startswith("coopsense: swarm over: ")]
    assert notices[0] == "coopsense: swarm over: the mission is under way (4 sensors, 30 ticks)"
    assert notices[-1].startswith("coopsense: swarm over: the mission is over after 30 ticks (")
    assert notices[-1].endswith(
        "4 of 4 sensors in it at the end; the parts answer for their maps until stopped (Ctrl-C)"
    )
    progress = [int(line.split()[4]) for line in notices[1:-1]]
    assert progress == sorted(progress)
    assert all(line.endswith(" of 30") for line in notices[1:-1])


MISSIONS, AT_ONCE = 100, 4
REPO = Path(__file__).resolve().parents[3]  # where `python -m tests.forked_missions` runs
TINY = {
    "seed": 1,
    "ticks": 3,
    "sensors": {"count": 2},
    "grid": {"x_min": -3, "x_max": 3, "y_min": -3, "y_max": 3, "cells_x": 5, "cells_y": 5},
}


async def missions_ended(endpoint: str, scenario: Path) -> list[dict[str, Any]]:
    """Run tests/forked_missions.py's MISSIONS missions on the router at `endpoint`, stopping
    each once its world is at the end; what it printed of every process's exit."""
    async with await Bus.open(BusConfig(mode="client", connect=[endpoint])) as bus:
        finals = bus.subscribe(f"{ROOT}/*/world/state")  # every mission's world, from the start
        runs = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "tests.forked_missions", endpoint, str(scenario),
            str(MISSIONS), str(AT_ONCE),
            stdout=asyncio.subprocess.PIPE,
            cwd=REPO,
        )  # fmt: skip
        stopped: set[str] = set()

        async def stop_each() -> None:
            while True:
                for item in await finals.get_batch():
                    swarm = item.key.split("/")[1]
                    if decode(item.payload, WorldState).final and swarm not in stopped:
                        stopped.add(swarm)
                        for _ in range(3):  # a Stop may be lost; a second one is harmless
                            bus.put(Keys(swarm).stop, encode(Stop(reason="test over")))

        stopper = asyncio.create_task(stop_each())
        try:
            assert runs.stdout is not None
            printed = await runs.stdout.read()
            await runs.wait()
        finally:
            stopper.cancel()
    assert runs.returncode == 0, runs.returncode
    return [json.loads(line) for line in printed.decode().splitlines()]


def test_a_hundred_tiny_missions_every_part_exits_0(router_endpoint: str, tmp_path: Path) -> None:
    """Every part ends as it should, through the entry point a part runs: its sessions closed,
    and nothing of zenoh left to the interpreter's finalization (a zenoh thread stopped by it
    aborts the process, -6). 200 processes (world, sensors), forked
    from one that imported the code once, 4 missions at a time: about 66 s of CPU."""
    scenario = tmp_path / "tiny.json"
    scenario.write_text(json.dumps(TINY))
    ended = asyncio.run(asyncio.wait_for(missions_ended(router_endpoint, scenario), 280))
    codes = Counter((e["part"], e["code"]) for e in ended)
    assert codes == {("world", 0): MISSIONS, ("sensors", 0): MISSIONS}, codes
