"""The router killed and restarted on the same endpoint mid-mission, with the parts started by
hand as real processes: every part reconnects by itself, and lockstep loses nothing (DESIGN.md
§7.3): no sensor is declared gone, the mission ends, and its maps and trajectories equal the
reference's bit for bit, the streaming books balanced."""

import asyncio
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from coopsense.broker_sim.reference import run_reference
from coopsense.cli.mission.orchestrate import collect_at_end
from coopsense.protocol.bus import Bus, BusConfig, free_tcp_endpoint
from coopsense.protocol.codec import encode
from coopsense.protocol.keys import Keys
from coopsense.protocol.messages import Stop
from coopsense.protocol.scenario import Scenario
from tests.processes import log_line, spawn, wait_for_json, world_at

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

# long enough that the mission is still under way when the router is back (about 40 ticks a
# second here on an idle machine)
SMALL = {"seed": 3, "ticks": 600, "sensors": {"count": 4}}
KILL_AT_TICK = 100
GAP = 3.0  # seconds the router stays away


def stop_all(procs: list[subprocess.Popen[bytes]]) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=30)


async def exit_codes(procs: list[subprocess.Popen[bytes]]) -> list[int]:
    return await asyncio.gather(*(asyncio.to_thread(p.wait, 30) for p in procs))


def logs_of(folder: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in folder.glob("*.log")}


@pytest.mark.asyncio
async def test_a_lockstep_mission_rides_out_a_router_restart_and_equals_the_reference(
    tmp_path: Path,
) -> None:
    endpoint = free_tcp_endpoint()
    scenario_file = tmp_path / "small.json"
    scenario_file.write_text(json.dumps(SMALL))
    sc = Scenario.model_validate(SMALL)
    keys = Keys("restart")
    router = spawn(["router", "-l", endpoint], tmp_path / "router.log")
    procs = [router]
    try:
        await asyncio.to_thread(log_line, tmp_path / "router.log", "router listening", 30)
        out = tmp_path / "out"
        common = ["-e", endpoint, "--scenario", str(scenario_file), "--swarm", "restart"]
        parts = [spawn(["world", *common, "--out", str(out)], tmp_path / "world.log")]
        parts += [
            spawn(["agents", "--ids", ids, *common], tmp_path / f"agents-{ids}.log")
            for ids in ("0-1", "2-3")
        ]
        procs += parts
        bus = await Bus.open(BusConfig(mode="client", connect=[endpoint]))
        try:
            states = bus.subscribe(keys.world_state, maxlen=4096)
            ending = asyncio.create_task(collect_at_end(bus, keys, sc))
            await asyncio.wait_for(world_at(states, KILL_AT_TICK), 120)

            router.kill()  # SIGKILL: every session loses its router at once
            router.wait(timeout=30)
            await asyncio.sleep(GAP)  # the outage itself: nothing to poll for
            router = spawn(["router", "-l", endpoint], tmp_path / "router-again.log")
            procs.append(router)
            await asyncio.to_thread(log_line, tmp_path / "router-again.log", "router listening", 30)

            result = await asyncio.wait_for(ending, 180)
            saved = await asyncio.to_thread(wait_for_json, out / "metrics.json", 60)
            bus.put(keys.stop, encode(Stop(reason="test over")))
            assert await exit_codes(parts) == [0, 0, 0]
        finally:
            await bus.close()
    finally:
        stop_all(procs)

    logs = await asyncio.to_thread(logs_of, tmp_path)
    for name, text in logs.items():
        assert "is gone" not in text, name
    assert "back on the router" in logs["world.log"]  # the outage did happen
    assert saved["faults"] == []
    assert result.faults == []
    assert result.alive_at_end == [0, 1, 2, 3]
    assert int(result.late.sum()) == 0
    assert result.radio.rejected.get("late-round", 0) == 0
    assert all(c.get("timeouts", 0) == 0 for c in result.sensor_counts)

    ref = run_reference(sc, with_loss=True, metrics_every=0)
    assert result.ticks == ref.ticks == SMALL["ticks"]
    assert np.array_equal(result.trajectory, ref.trajectory)
    for variant, ours in result.maps.items():
        assert np.array_equal(ours, ref.maps[variant], equal_nan=True), variant
    assert np.array_equal(result.centralized, ref.centralized, equal_nan=True)
    assert result.mass_error() < 1e-9
    saved_maps = await asyncio.to_thread(np.load, out / "maps.npz")
    assert np.array_equal(saved_maps["stream"], ref.maps["stream"], equal_nan=True)
