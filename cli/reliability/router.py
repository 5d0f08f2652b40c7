"""The router killed (SIGKILL) and started again on the same endpoint mid-mission: a check.

The router, the world and the sensor workers run as separate processes (`coopsense router`,
`world`, `agents`), as on machines of their own; the router is killed once the world is at
`kill_at` and started again `gap` seconds later. Every part must reconnect by itself
(DESIGN.md §7.3). In lockstep, which waits, nothing is lost: no sensor is declared gone, the
mission ends, every part exits 0, and its maps and trajectories equal the reference's bit for
bit, the streaming books balanced.
"""

from __future__ import annotations

import asyncio
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.coverage import mission_ticks
from coopsense.agents.fusion import STREAM
from coopsense.broker_sim import metrics
from coopsense.broker_sim.field import truth
from coopsense.broker_sim.reference import run_reference
from coopsense.cli.mission.orchestrate import EmulatorResult, collect_at_end, split_ids
from coopsense.cli.mission.processes import logged, spawn_part, world_at
from coopsense.cli.reliability.check import RMSE_BOUND, Check
from coopsense.protocol.bus import Bus, BusConfig, free_tcp_endpoint
from coopsense.protocol.codec import encode
from coopsense.protocol.keys import Keys
from coopsense.protocol.messages import Stop
from coopsense.protocol.scenario import Scenario

_START_SECONDS = 60.0  # for a part to start and say so in its log
_EXIT_SECONDS = 30.0
_SECONDS_PER_TICK = 0.5  # a bound: lockstep runs tens of ticks a second here


@dataclass
class _Run:
    """What a mission with its router restarted left: the result, exit codes and logs."""

    result: EmulatorResult
    codes: list[int]
    logs: dict[str, str] = field(default_factory=dict)
    outage: float = 0.0  # seconds from the kill to the new router listening


def router_restarted(sc: Scenario, swarm: str, kill_at: int, gap: float) -> Check:
    """The mission `sc` with its router SIGKILLed at tick `kill_at` and started again on its
    endpoint `gap` seconds later; judged as lockstep or real time, as `sc` runs."""
    realtime = sc.emulator.timing == "realtime"
    check = Check(
        "router killed and restarted" + (" (real time)" if realtime else ""),
        f"the router, a process of its own, SIGKILLed at tick {kill_at} of {mission_ticks(sc)} "
        f"and started again on the same endpoint {gap:g} s later; the world and 2 sensor "
        "workers reconnect by themselves "
        + (f"(real time, {sc.emulator.tick_rate:g} ticks/s)" if realtime else "(lockstep)"),
        "no sensor declared gone; the mission ends and every part exits 0; the books balance "
        "to 1e-9; "
        + (
            "the sensors count the ticks the gap took from them (its readings are lost with "
            "them); every sensor knows the same cells, and on those its map RMSE is at most "
            f"{RMSE_BOUND}x the fusion centre's"
            if realtime
            else "maps and trajectories equal the reference's bit for bit"
        ),
    )
    with tempfile.TemporaryDirectory(prefix="coopsense-router-") as tmp:
        run = asyncio.run(_mission(sc, swarm, kill_at, gap, Path(tmp)))
        run.logs = {p.name: p.read_text() for p in Path(tmp).glob("*.log")}
    gone = sum(text.count("is gone") for text in run.logs.values())
    back = sum(text.count("back on the router") for text in run.logs.values())
    books = run.result.mass_error()
    check.measured = {
        "router away (s)": round(run.outage, 2),
        "parts back on the router": back,
        "sensors declared gone": gone,
        "exit codes": run.codes,
        "books error": f"{books:.1e}",
    }
    judged = _realtime(run, check) if realtime else _lockstep(run, check)
    check.happened &= back >= 1
    check.held = judged and gone == 0 and run.codes == [0] * len(run.codes) and books < 1e-9
    return check


def _lockstep(run: _Run, check: Check) -> bool:
    """Lockstep waits: the mission equals the reference's bit for bit."""
    result = run.result
    ref = run_reference(result.scenario, with_loss=True, metrics_every=0)
    equal = np.array_equal(result.trajectory, ref.trajectory) and all(
        np.array_equal(ours, ref.maps[v], equal_nan=True) for v, ours in result.maps.items()
    )
    check.measured["maps and trajectories equal the reference's"] = equal
    check.happened = True
    return equal


def _realtime(run: _Run, check: Check) -> bool:
    """Real time goes on: the sensors cut off lose the gap's ticks (and count them), readings
    included, so a cell only the gap's readings covered stays unknown to the swarm; on the
    cells it knows, every sensor knows the same and the maps stay sound."""
    result = run.result
    sensors = max(1, sum(1 for c in result.sensor_counts if c))
    missed = result.counted("missed-ticks") / sensors
    stream = result.maps[STREAM]
    known = ~np.isnan(stream)
    shared: NDArray[np.bool_] = np.all(known, axis=0)
    lost = int(((result.centralized_confidence > 0) & ~shared).sum())
    centre = float(metrics.map_rmse(result.centralized, truth(result.scenario), shared))
    worst = float(metrics.map_rmse(stream, truth(result.scenario), shared).max())
    check.measured |= {
        "ticks missed per sensor (the gap's ticks)": (
            f"{missed:.1f} ({run.outage * result.scenario.emulator.tick_rate:.1f})"
        ),
        "cells the fusion centre has and the swarm lost": lost,
        "cells some sensors know and others not": int((known.any(axis=0) & ~shared).sum()),
        "worst RMSE / fusion centre's (cells the swarm knows)": (
            f"{worst:.4f} / {centre:.4f} = {worst / centre:.3f}"
        ),
    }
    check.happened = missed > 0
    return bool((known == shared).all()) and worst <= RMSE_BOUND * centre


async def _mission(sc: Scenario, swarm: str, kill_at: int, gap: float, tmp: Path) -> _Run:
    endpoint = free_tcp_endpoint()
    scenario_file = tmp / "scenario.json"
    scenario_file.write_text(sc.model_dump_json())
    keys = Keys(swarm)
    procs = [spawn_part(["router", "-l", endpoint], tmp / "router.log")]
    try:
        await asyncio.to_thread(logged, tmp / "router.log", "router listening", _START_SECONDS)
        common = ["-e", endpoint, "--scenario", str(scenario_file), "--swarm", swarm]
        parts = [spawn_part(["world", *common], tmp / "world.log")]
        for ids in split_ids(sc.sensors.count, 2):
            name = f"{ids[0]}-{ids[-1]}"
            parts.append(spawn_part(["agents", "--ids", name, *common], tmp / f"agents-{name}.log"))
        procs += parts
        async with await Bus.open(BusConfig(mode="client", connect=[endpoint])) as bus:
            states = bus.subscribe(keys.world_state, maxlen=4096)
            ending = asyncio.create_task(collect_at_end(bus, keys, sc))
            timeout = sc.emulator.start_timeout + kill_at
            await asyncio.wait_for(world_at(states, kill_at), timeout)
            outage = await _restart(procs, endpoint, gap, tmp)
            result = await asyncio.wait_for(ending, 60 + _SECONDS_PER_TICK * mission_ticks(sc))
            bus.put(keys.stop, encode(Stop(reason="check over")))
            codes = await asyncio.gather(*(asyncio.to_thread(p.wait, _EXIT_SECONDS) for p in parts))
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=_EXIT_SECONDS)
    return _Run(result, codes, outage=outage)


async def _restart(
    procs: list[subprocess.Popen[bytes]], endpoint: str, gap: float, tmp: Path
) -> float:
    """SIGKILL the router (procs[0]), start another on its endpoint `gap` s later; returns
    the seconds from the kill to the new one listening."""
    killed = time.monotonic()
    procs[0].kill()  # SIGKILL: every session loses its router at once
    await asyncio.to_thread(procs[0].wait, _EXIT_SECONDS)
    await asyncio.sleep(gap)  # the outage itself
    procs.append(spawn_part(["router", "-l", endpoint], tmp / "router-again.log"))
    await asyncio.to_thread(logged, tmp / "router-again.log", "router listening", _START_SECONDS)
    return time.monotonic() - killed
