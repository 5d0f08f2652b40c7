"""Benchmark of the lockstep emulator over real Zenoh against the reference, in one run.

Runs the same scenario (the paper's, for `ticks` ticks) in the reference simulation and over
Zenoh (embedded router, world/radio/fusion in one worker, sensors over `procs` workers) and
reports both rates and their ratio. Frames and bytes per tick come from the sans-IO twin of the
emulator on the same scenario (`broker_sim.lockstep`), which sends exactly the emulator's
messages in the same wire format (counting them on the wire would load the machine being
measured).
"""

from __future__ import annotations

import asyncio
import time
from collections import Counter
from typing import Any

from coopsense.broker_sim.lockstep import run_lockstep_inprocess
from coopsense.broker_sim.reference import run_reference
from coopsense.cli.mission.orchestrate import run_emulated
from coopsense.protocol.scenario import Scenario


def traffic_per_tick(scenario: Scenario, ticks: int) -> dict[str, float]:
    """Messages and bytes per tick by key kind, from a sans-IO lockstep run."""
    count: Counter[str] = Counter()
    size: Counter[str] = Counter()

    def tally(kind: str, data: bytes) -> None:
        count[kind] += 1
        size[kind] += len(data)

    run_lockstep_inprocess(scenario, ticks, tally)
    row: dict[str, float] = {}
    for kind in sorted(count):
        row[f"{kind} msgs"] = count[kind] / ticks
        row[f"{kind} bytes"] = size[kind] / ticks
    row["all msgs"] = sum(count.values()) / ticks
    row["all bytes"] = sum(size.values()) / ticks
    return row


def bench_lockstep(ticks: int = 200, procs: int = 2) -> dict[str, Any]:
    scenario = Scenario(ticks=ticks)
    start = time.perf_counter()
    run_reference(scenario, metrics_every=0)
    reference_tps = ticks / (time.perf_counter() - start)
    result = asyncio.run(run_emulated(scenario, procs=procs, swarm="bench"))
    return {
        "sensors": scenario.sensors.count,
        "ticks": ticks,
        "sensor_processes": procs,
        "emulator_ticks_per_s": result.ticks_per_second,
        "reference_ticks_per_s": reference_tps,
        "emulator_over_reference": result.ticks_per_second / reference_tps,
        "target_ticks_per_s": 20.0,
        "traffic_per_tick": traffic_per_tick(scenario, min(ticks, 50)),
    }
