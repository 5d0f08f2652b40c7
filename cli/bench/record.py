"""Benchmark of `--record`: the lockstep mission's ticks per second with and without it.

Runs the paper scenario (for `ticks` ticks) over Zenoh as `coopsense run` does, `rounds` times
each way, alternated (off, on, off, on, ...) so that both see the same load, and reports each
run's ticks per second (the world's own count over the mission's wall time), the medians,
what recording costs (1 - with / without, target at most `TARGET_COST`) and the recording's
size. On a loaded machine the runs' spread can exceed the cost; the recorder's own CPU per
tick (`recorder_ms_per_tick`, on the sans-IO twin's messages) and its share of a tick at the
rate without recording say it apart from the load.
"""

from __future__ import annotations

import asyncio
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from coopsense.broker_sim.lockstep import run_lockstep_inprocess
from coopsense.broker_sim.recorder import Recorder
from coopsense.cli.mission.orchestrate import run_emulated
from coopsense.protocol.keys import Keys
from coopsense.protocol.scenario import Scenario

TARGET_COST = 0.10  # recording costs at most 10% of a mission's ticks per second


def recorder_ms_per_tick(scenario: Scenario, ticks: int, folder: Path) -> float:
    """The recorder's own work per tick, in ms of CPU: the messages of `ticks` ticks of the
    mission (from the sans-IO twin, `broker_sim.lockstep`, two hosts) written into a file
    (the radio's decisions and the Foxglove scenes included; not the bus's tap)."""
    said: list[tuple[str, bytes]] = []
    run_lockstep_inprocess(scenario, ticks, lambda kind, data: said.append((kind, data)), 2)
    keys = Keys("bench")
    where = {"world/tick": keys.tick("0-9"), "world/control": keys.control("0-9")}
    where |= {"radio/tx": keys.tx("0-9"), "world/state": keys.world_state}
    where |= {"fusion/readings": keys.fusion_readings}
    heard = {r: list(range(scenario.sensors.count)) for r in range(scenario.sensors.count)}
    slots = ticks * (scenario.consensus.iterations + 1)
    with (folder / "twin.mcap").open("wb") as stream:
        started = time.process_time()
        recorder = Recorder(stream, scenario, "bench", time.time_ns())
        for kind, data in said:
            if kind in where:
                recorder.sample(where[kind], data, time.time_ns())
        for k in range(slots):  # every receiver hearing every sender: the most a slot says
            recorder.decision(k, 0, heard, time.time_ns())
        recorder.finish()
        return 1000 * (time.process_time() - started) / ticks


def bench_record(ticks: int = 200, procs: int | None = None, rounds: int = 2) -> dict[str, Any]:
    scenario = Scenario(ticks=ticks)
    rates: dict[bool, list[float]] = {False: [], True: []}
    size = 0
    with tempfile.TemporaryDirectory(prefix="coopsense-bench-record-") as tmp:
        path = Path(tmp) / "bench.mcap"
        for _ in range(rounds):
            for recording in (False, True):
                record = path if recording else None
                result = asyncio.run(
                    run_emulated(scenario, procs=procs, swarm="bench-record", record=record)
                )
                rates[recording].append(result.ticks_per_second)
                if recording:
                    size = path.stat().st_size
        own_ms = recorder_ms_per_tick(scenario, min(ticks, 100), Path(tmp))
    without, with_ = statistics.median(rates[False]), statistics.median(rates[True])
    cost = 1.0 - with_ / without if without > 0 else 0.0
    return {
        "sensors": scenario.sensors.count,
        "ticks": ticks,
        "sensor_processes": procs,
        "runs_each": rounds,
        "ticks_per_s_without": rates[False],
        "ticks_per_s_with": rates[True],
        "median_without": without,
        "median_with": with_,
        "cost": cost,
        "target_cost": TARGET_COST,
        "holds": cost <= TARGET_COST,
        "recorder_cpu_ms_per_tick": own_ms,
        "recorder_cpu_share_of_a_tick": own_ms * without / 1000,
        "recording_bytes": size,
        "recording_bytes_per_tick": size / ticks,
    }
