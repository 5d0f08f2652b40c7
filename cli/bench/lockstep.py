"""Benchmark of the lockstep emulator over real Zenoh against the reference, in one run.

Runs the same scenario (the paper's, for `ticks` ticks) in the reference simulation and over
Zenoh (embedded router, world/radio/fusion in one worker, sensors over `procs` workers) and
reports both rates and their ratio, and what each costs in CPU per sensor and tick (the
workers' all together, sampled from /proc between the mission's first tick and its last; the
reference's in this process) and the ratio of those. Frames and bytes per tick come from the
sans-IO twin of the emulator on the same scenario (`broker_sim.lockstep`), which sends exactly
the emulator's messages in the same wire format (counting them on the wire would load the
machine being measured).
"""

from __future__ import annotations

import asyncio
import time
from collections import Counter
from typing import Any

from coopsense.broker_sim.lockstep import run_lockstep_inprocess
from coopsense.broker_sim.reference import run_reference
from coopsense.cli.bench.procs import ProcSampler, reference_cpu_per_sensor_tick, swarm_marker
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


def bench_lockstep(ticks: int = 200, procs: int | None = None, sensors: int = 20) -> dict[str, Any]:
    scenario = Scenario.model_validate({"ticks": ticks, "sensors": {"count": sensors}})
    reference_cpu = reference_cpu_per_sensor_tick(scenario, ticks)
    start = time.perf_counter()
    run_reference(scenario, metrics_every=0)
    reference_tps = ticks / (time.perf_counter() - start)
    window: list[float] = []  # wall time of the first tick, then of the last

    def on_tick(tick: int, total: int) -> None:
        if (tick >= 1 and not window) or tick >= total:
            window.append(time.monotonic())

    with ProcSampler(swarm_marker("bench")) as seen:
        result = asyncio.run(run_emulated(scenario, procs=procs, swarm="bench", progress=on_tick))
    seconds = window[-1] - window[0] if len(window) > 1 else 0.0
    cpu = seen.cpu_between(window[0], window[-1]) if seconds > 0 else 0.0
    done = result.ticks_per_second * seconds * sensors  # sensor-ticks in the window
    emulator_cpu = 1000 * cpu / done if done > 0 else 0.0
    return {
        "sensors": sensors,
        "ticks": ticks,
        "sensor_processes": result.procs,
        "emulator_ticks_per_s": result.ticks_per_second,
        "reference_ticks_per_s": reference_tps,
        "emulator_over_reference": result.ticks_per_second / reference_tps,
        "emulator_cpu_ms_per_sensor_tick": emulator_cpu,
        "reference_cpu_ms_per_sensor_tick": reference_cpu,
        "cpu_over_reference": emulator_cpu / reference_cpu if reference_cpu > 0 else None,
        "traffic_per_tick": traffic_per_tick(scenario, min(ticks, 50)),
    }
