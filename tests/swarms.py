"""A small live swarm started as a user would by hand (a router, `coopsense world`, two
`coopsense agents`), for the tests of the commands that attach to one (watch, map). It runs a
short mission and keeps serving queries until it gets a Stop; every process is stopped and
reaped when the context ends, failure or not.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from coopsense.protocol.bus import Bus, BusConfig, Router
from coopsense.protocol.codec import decode, encode
from coopsense.protocol.keys import Keys
from coopsense.protocol.messages import HistoryReply, MapReply, Stop, f64
from coopsense.protocol.scenario import Scenario
from tests.processes import spawn

# Small and quick: 4 sensors on a 9 x 7 grid, a 40-tick mission of a second or two; every map
# runs, so that the commands have variants to choose among.
SMALL: dict[str, Any] = {
    "seed": 3,
    "ticks": 40,
    "sensors": {"count": 4, "start_corner": [-3.0, -3.0]},
    "grid": {"x_min": -3, "x_max": 3, "y_min": -3, "y_max": 3, "cells_x": 9, "cells_y": 7},
    "consensus": {"maps": "all"},
}


START = 90.0  # seconds for the processes to start and the mission to finish


WAIT = 30.0  # bound on one command against a live swarm


@dataclass(frozen=True)
class LiveSwarm:
    endpoint: str
    scenario_file: Path
    scenario: Scenario
    swarm: str

    @property
    def last_tick(self) -> int:
        """The mission's last tick, the one every part has finished."""
        assert self.scenario.ticks is not None
        return self.scenario.ticks - 1

    @property
    def args(self) -> list[str]:
        """The options every command needs to find this swarm."""
        return ["-e", self.endpoint, "--scenario", str(self.scenario_file), "--swarm", self.swarm]


def _reap(procs: list[subprocess.Popen[bytes]], grace: float) -> None:
    """Wait `grace` seconds for them to exit, then SIGTERM, then SIGKILL."""
    for step in ("wait", "terminate", "kill"):
        for proc in procs:
            if proc.poll() is None and step == "terminate":
                proc.terminate()
            elif proc.poll() is None and step == "kill":
                proc.kill()
        deadline = time.monotonic() + grace
        for proc in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        if all(p.poll() is not None for p in procs):
            return


async def _until_serving(
    endpoint: str, sc: Scenario, swarm: str, procs: list[subprocess.Popen[bytes]]
) -> None:
    """Until the mission is over and every sensor has fused its last tick."""
    keys = Keys(swarm)
    last = (sc.ticks or 0) - 1
    async with await Bus.open(BusConfig(mode="client", connect=[endpoint])) as bus:
        async with asyncio.timeout(START):
            while True:
                for proc in procs:
                    if proc.poll() is not None:
                        raise RuntimeError(f"{proc.args!r} exited with {proc.returncode}")
                history = await bus.get(keys.world_history, timeout=2.0)
                maps = await bus.get(keys.agent_map("*"), timeout=2.0)
                done = bool(history) and decode(history[0].payload, HistoryReply).ticks == sc.ticks
                ticks = [decode(r.payload, MapReply).tick for r in maps]
                if done and len(ticks) == sc.sensors.count and min(ticks) >= last:
                    return
                await asyncio.sleep(0.1)


async def _stop(endpoint: str, swarm: str) -> None:
    async with await Bus.open(BusConfig(mode="client", connect=[endpoint])) as bus:
        pub = bus.publisher(Keys(swarm).stop)
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(pub.wait_matched(), 2.0)
        for _ in range(3):  # a first put may be lost; a second Stop is harmless
            pub.put(encode(Stop(reason="test over")))
            await asyncio.sleep(0.05)


@contextlib.contextmanager
def running_swarm(folder: Path, swarm: str) -> Iterator[LiveSwarm]:
    """A router in this process, the world and two batches of sensors in children."""
    sc = Scenario.model_validate(SMALL)
    scenario_file = folder / "small.json"
    scenario_file.write_text(json.dumps(SMALL))
    with Router() as router:
        live = LiveSwarm(router.endpoint, scenario_file, sc, swarm)
        procs: list[subprocess.Popen[bytes]] = []
        try:
            procs.append(spawn(["world", *live.args], folder / "world.log"))
            procs.append(spawn(["agents", "--ids", "0-1", *live.args], folder / "a.log"))
            procs.append(spawn(["agents", "--ids", "2-3", *live.args], folder / "b.log"))
            try:
                asyncio.run(_until_serving(router.endpoint, sc, swarm, procs))
            except (RuntimeError, TimeoutError) as err:
                logs = "\n".join(p.read_text() for p in sorted(folder.glob("*.log")))
                raise RuntimeError(f"the swarm did not come up: {err!r}\n{logs}") from None
            yield live
        finally:
            with contextlib.suppress(Exception):
                asyncio.run(asyncio.wait_for(_stop(router.endpoint, swarm), 10.0))
            _reap(procs, grace=10.0)
            assert all(p.poll() is not None for p in procs), "a swarm process outlived the test"


def reply_of(source: str, maps: dict[str, Any], tick: int = 0) -> MapReply:
    """A MapReply whose maps are NaN where unknown, confidence 1 where known."""
    est = np.vstack([np.asarray(m, dtype=float) for m in maps.values()])
    known = ~np.isnan(est)
    return MapReply(
        source=source,
        tick=tick,
        variants=list(maps),
        estimate=f64(np.where(known, est, 0.0)),
        confidence=f64(known),
        known=f64(known),
    )
