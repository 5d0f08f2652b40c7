"""A sensor process frozen past its lease (SIGSTOP, then SIGCONT) over real Zenoh: declared
gone while frozen, back after as new incarnations from its checkpoints, and the mission ends."""

from __future__ import annotations

import asyncio
import json
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from coopsense.protocol.codec import decode
from coopsense.protocol.keys import Keys
from coopsense.protocol.messages import MapReply
from tests.conftest import OpenClient
from tests.processes import log_line, spawn, token_event, wait_for_json, world_at

LEASE = 2.0  # seconds; zenoh's default (10 s) could not lapse within the freeze below
FREEZE = 3 * LEASE


@pytest.mark.slow
@pytest.mark.timeout(240)
@pytest.mark.asyncio
async def test_a_batch_frozen_past_its_lease_is_declared_gone_and_rejoins_after(
    router_endpoint: str, open_client: OpenClient, tmp_path: Path
) -> None:
    scenario = tmp_path / "s.json"
    mission = {
        "seed": 8,
        "ticks": 1000,
        "sensors": {"count": 4},
        "emulator": {"checkpoint_every": 10, "lease": LEASE},
    }
    scenario.write_text(json.dumps(mission))
    keys = Keys("frozen")
    common = ["-e", router_endpoint, "--scenario", str(scenario), "--swarm", "frozen"]
    out = tmp_path / "out"
    procs = [spawn(["world", *common, "--out", str(out)], tmp_path / "world.log")]
    procs.append(spawn(["agents", "--ids", "0-1", *common], tmp_path / "0-1.log"))
    saved = tmp_path / "checkpoints"
    frozen = spawn(
        ["agents", "--ids", "2-3", *common, "--checkpoint-dir", str(saved)], tmp_path / "2-3.log"
    )
    procs.append(frozen)
    bus = await open_client()
    states = bus.subscribe(keys.world_state)
    alive = bus.watch_liveliness(keys.alive("sensor", "*"))
    try:
        async with asyncio.timeout(60):
            await world_at(states, 60)
        before = decode((await bus.get(keys.agent_map(2), timeout=5))[0].payload, MapReply)
        loop = asyncio.get_running_loop()
        os.kill(frozen.pid, signal.SIGSTOP)
        thaw_at = loop.time() + FREEZE
        try:
            # gone while still frozen: the lease, not a goodbye, took the token
            await asyncio.wait_for(token_event(alive, keys.alive("sensor", 2), alive=False), FREEZE)
            await asyncio.sleep(max(0.0, thaw_at - loop.time()))
        finally:
            os.kill(frozen.pid, signal.SIGCONT)
        # started again in place (same pid), its sensors restored from their checkpoints
        await asyncio.to_thread(log_line, tmp_path / "2-3.log", "sensor 3 rejoins the mission", 60)
        result = wait_for_json(out / "metrics.json", 150)  # the mission went on to its end
        after = decode((await bus.get(keys.agent_map(2), timeout=5))[0].payload, MapReply)
        assert frozen.poll() is None  # the same process (pid), started again in place
    finally:
        for proc in procs:
            proc.kill()
            proc.wait(timeout=30)
    said = log_line(tmp_path / "2-3.log", "this process was frozen for", 5)
    assert f"longer than the lease ({LEASE:g} s)" in said
    assert "its checkpoint of tick" in log_line(tmp_path / "2-3.log", "sensor 2 rejoins", 5)
    faults = result["faults"]
    assert isinstance(faults, list)
    for sensor in (2, 3):
        gone = [f["tick"] for f in faults if f["kind"] == "gone" and f["sensors"] == [sensor]]
        back = [f["tick"] for f in faults if f["kind"] == "back" and f["sensors"] == [sensor]]
        assert len(gone) == len(back) == 1, faults
        assert back[0] > gone[0] >= 60
    # a newer incarnation, restored from a checkpoint of before the freeze, not the frozen state
    assert after.counts["incarnation"] > before.counts["incarnation"]
    assert after.tick == result["scenario"]["ticks"] - 1  # type: ignore[index]
    assert np.isfinite(after.estimate[after.known > 0]).all()
