"""Run a whole emulated mission from one process: router, parts in workers, results back.

`run_emulated` starts an embedded router on a free loopback port, the world (with radio and
fusion centre; in real time the radio apart) in one worker process and the sensors spread over
`procs` worker processes -
each started as the same `coopsense world` / `coopsense agents` command a user would type on
another machine - follows the world's ticks, then fetches every sensor's maps, the centralized
map, the world's history and the radio's counts over Zenoh, and stops everything. No child is
left behind: on any failure or interrupt the workers get a Stop, then SIGTERM, then SIGKILL.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from agents.coverage import mission_ticks
from agents.fusion import MAPS
from protocol.bus import Bus, BusConfig, Router
from protocol.codec import decode, encode
from protocol.keys import Keys
from protocol.messages import HistoryReply, MapReply, RadioStats, Stop, WorldState
from protocol.scenario import Scenario

FloatArray = NDArray[np.float64]
_QUERY_TIMEOUT = 10.0


class MissionFailedError(RuntimeError):
    """A part of the swarm died or the mission did not finish; the message says which."""


@dataclass
class EmulatorResult:
    """What an emulated mission returns. Maps are (n, C), NaN where a sensor knows nothing."""

    scenario: Scenario
    ticks: int
    maps: dict[str, FloatArray]
    confidence: dict[str, FloatArray]
    centralized: FloatArray
    centralized_confidence: FloatArray
    trajectory: FloatArray
    leader: FloatArray
    late: NDArray[np.int64]
    radio: RadioStats
    wall_seconds: float
    procs: int
    sensor_counts: list[dict[str, int]] = field(default_factory=list)
    sensor_books: list[dict[str, float]] = field(default_factory=list)

    @property
    def ticks_per_second(self) -> float:
        return self.ticks / self.wall_seconds if self.wall_seconds > 0 else 0.0


def split_ids(n: int, procs: int) -> list[list[int]]:
    """Sensor ids spread as evenly as possible over `procs` processes (none empty)."""
    procs = max(1, min(procs, n))
    return [list(chunk) for chunk in np.array_split(np.arange(n), procs)]


def _spawn(args: list[str], log_dir: Path, name: str) -> subprocess.Popen[bytes]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with (log_dir / f"{name}.log").open("wb") as log:  # the child keeps its own descriptor
        return subprocess.Popen(  # noqa: S603 - our own interpreter running our own CLI
            [sys.executable, "-m", "cli", *args],
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            start_new_session=True,  # our Ctrl-C reaches us; we stop the workers ourselves
        )


def _reap(workers: dict[str, subprocess.Popen[bytes]], grace: float) -> dict[str, int]:
    """Wait for the workers to exit, then terminate, then kill. Returns their exit codes."""
    deadline = time.monotonic() + grace
    for sig_step in ("wait", "terminate", "kill"):
        for proc in workers.values():
            if proc.poll() is None:
                if sig_step == "terminate":
                    proc.terminate()
                elif sig_step == "kill":
                    proc.kill()
        for proc in workers.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        if all(p.poll() is not None for p in workers.values()):
            break
        deadline = time.monotonic() + 3.0
    return {name: p.returncode for name, p in workers.items()}


async def _fetch_maps(bus: Bus, keys: Keys, scenario: Scenario, last_tick: int) -> list[MapReply]:
    """Every sensor's maps once it has finished the last tick (bounded retries)."""
    n = scenario.sensors.count
    deadline = time.monotonic() + _QUERY_TIMEOUT
    got: dict[int, MapReply] = {}
    while len(got) < n and time.monotonic() < deadline:
        for reply in await bus.get(keys.agent_map("*"), timeout=_QUERY_TIMEOUT):
            msg = decode(reply.payload, MapReply)
            _, ident = keys.sensor_of(reply.key)
            if msg.tick >= last_tick:
                got[ident] = msg
        if len(got) < n:
            await asyncio.sleep(0.05)
    if len(got) < n:
        missing = sorted(set(range(n)) - set(got))
        raise MissionFailedError(f"no final map from sensors {missing[:10]}")
    return [got[i] for i in range(n)]


async def _fetch_one(bus: Bus, selector: str, check: Callable[[bytes], bool]) -> bytes:
    deadline = time.monotonic() + _QUERY_TIMEOUT
    while time.monotonic() < deadline:
        for reply in await bus.get(selector, timeout=_QUERY_TIMEOUT):
            if check(reply.payload):
                return reply.payload
        await asyncio.sleep(0.05)
    raise MissionFailedError(f"no answer on {selector}")


async def _follow(
    bus: Bus,
    keys: Keys,
    total: int,
    workers: dict[str, subprocess.Popen[bytes]],
    progress: Callable[[int, int], None] | None,
    stop: asyncio.Event,
) -> None:
    states = bus.subscribe(keys.world_state, maxlen=1024)
    while True:
        for name, proc in workers.items():
            if proc.poll() is not None:
                raise MissionFailedError(f"{name} exited early with code {proc.returncode}")
        if stop.is_set():
            raise KeyboardInterrupt
        try:
            items = await asyncio.wait_for(states.get_batch(), 0.25)
        except TimeoutError:
            continue
        for item in items:
            state = decode(item.payload, WorldState)
            if progress is not None:
                progress(min(state.tick, total), total)
            if state.final:
                return


async def run_emulated(
    scenario: Scenario,
    *,
    procs: int = 2,
    swarm: str = "run",
    progress: Callable[[int, int], None] | None = None,
    stop: asyncio.Event | None = None,
    log_dir: Path | None = None,
) -> EmulatorResult:
    """Run the mission over Zenoh in worker processes; raises MissionFailedError on failure."""
    stop = stop or asyncio.Event()
    keys = Keys(swarm)
    total = mission_ticks(scenario)
    groups = split_ids(scenario.sensors.count, procs)
    with tempfile.TemporaryDirectory(prefix="coopsense-") as tmp, Router() as router:
        logs = log_dir or Path(tmp)
        logs.mkdir(parents=True, exist_ok=True)
        scenario_file = Path(tmp) / "scenario.json"
        scenario_file.write_text(json.dumps(scenario.model_dump(mode="json")))
        common = ["-e", router.endpoint, "--scenario", str(scenario_file), "--swarm", swarm]
        workers: dict[str, subprocess.Popen[bytes]] = {}
        bus = await Bus.open(BusConfig(mode="client", connect=[router.endpoint]))
        try:
            if scenario.emulator.timing == "realtime":
                # the radio gets a process of its own: its work would make the clock slip
                world_roles = ["--role", "world", "--role", "fusion"]
                workers["world"] = _spawn(["world", *world_roles, *common], logs, "world")
                workers["radio"] = _spawn(["world", "--role", "radio", *common], logs, "radio")
            else:
                workers["world"] = _spawn(["world", *common], logs, "world")
            for k, ids in enumerate(groups):
                spec = f"{ids[0]}-{ids[-1]}"
                workers[f"sensors-{k}"] = _spawn(
                    ["agents", "--ids", spec, *common], logs, f"sensors-{k}"
                )
            await _follow(bus, keys, total, workers, progress, stop)
            replies = await _fetch_maps(bus, keys, scenario, total - 1)
            fusion = decode(
                await _fetch_one(
                    bus, keys.fusion_map, lambda b: decode(b, MapReply).tick >= total - 1
                ),
                MapReply,
            )
            history = decode(
                await _fetch_one(bus, keys.world_history, lambda _: True), HistoryReply
            )
            radio = decode(await _fetch_one(bus, keys.radio_stats, lambda _: True), RadioStats)
        finally:
            with contextlib.suppress(Exception):
                bus.put(keys.stop, encode(Stop(reason="mission over")))
                await asyncio.sleep(0.05)
            await bus.close()
            codes = _reap(workers, grace=10.0)
    bad = {name: code for name, code in codes.items() if code not in (0, None)}
    if bad:
        raise MissionFailedError(f"workers exited badly: {bad}")
    return _assemble(scenario, replies, fusion, history, radio, len(groups))


def _assemble(
    scenario: Scenario,
    replies: list[MapReply],
    fusion: MapReply,
    history: HistoryReply,
    radio: RadioStats,
    procs: int,
) -> EmulatorResult:
    maps, confidence = {}, {}
    for v in MAPS:
        rows = [r.variants.index(v) for r in replies]
        est = np.array([r.estimate[k] for r, k in zip(replies, rows, strict=True)])
        known = np.array([r.known[k] for r, k in zip(replies, rows, strict=True)]) > 0
        maps[v] = np.where(known, est, np.nan)
        confidence[v] = np.array([r.confidence[k] for r, k in zip(replies, rows, strict=True)])
    dims = history.dims
    central = np.where(fusion.known[0] > 0, fusion.estimate[0], np.nan)
    return EmulatorResult(
        scenario=scenario,
        ticks=history.ticks,
        maps=maps,
        confidence=confidence,
        centralized=central,
        centralized_confidence=fusion.confidence[0].copy(),
        trajectory=history.trajectory.reshape(history.ticks + 1, history.n, dims),
        leader=history.leader.copy(),
        late=history.late.copy(),
        radio=radio,
        wall_seconds=history.wall_seconds,
        procs=procs,
        sensor_counts=[dict(r.counts) for r in replies],
        sensor_books=[dict(r.books) for r in replies],
    )
