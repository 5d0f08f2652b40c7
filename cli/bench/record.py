"""Benchmark of `--record`: the lockstep mission's ticks per second with and without it.

Runs the paper scenario (for `ticks` ticks) over Zenoh as `coopsense run` does, `rounds` times
each way, alternated (off, on, off, on, ...) so that both see the same load, and reports each
run's ticks per second (the world's own count over the mission's wall time), the medians,
what recording costs (1 - with / without, target at most `TARGET_COST`) and the recording's
size.
"""

from __future__ import annotations

import asyncio
import statistics
import tempfile
from pathlib import Path
from typing import Any

from coopsense.cli.mission.orchestrate import run_emulated
from coopsense.protocol.scenario import Scenario

TARGET_COST = 0.10  # recording costs at most 10% of a mission's ticks per second


def bench_record(ticks: int = 200, procs: int = 2, rounds: int = 2) -> dict[str, Any]:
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
        "recording_bytes": size,
        "recording_bytes_per_tick": size / ticks,
    }
