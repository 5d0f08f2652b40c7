"""Benchmark of the real-time emulator: the largest swarm that holds the wall clock.

For each swarm size n it runs `ticks` real-time ticks at `emulator.tick_rate` (10 ticks/s at
time scale 1) over Zenoh, on the paper scenario grown to n sensors (`scaled_scenario`, the grid
kept at `cells_per_axis` squared), and reports the achieved tick rate, the share of phases that
ended late because their process was too busy, the share of frames that came too late for their
round, the share of ticks sensors skipped to catch up, the CPU all worker processes (world,
radio, fusion centre and sensors) used and its cost per sensor tick beside what the same
scenario costs in the reference simulation in this process (and the ratio), and the sensor
processes' resident memory; and, after the mission's last third without sensing, how far the
worst sensor's streaming map is from the fusion centre's (RMSE over the centre's) and the
swarm's books. A size holds real time when every part of the criterion holds, each reported:
fewer than 1% of frames late and fewer than 1% of phases overrun (`cli.mission.realtime_held`,
the rule `coopsense run` warns by), no tick skipped, every streaming map within 1.01x of the
centre's after the quiet ticks, and the world at 95% of its rate at least. `hog` runs it on an
overloaded machine: a busy loop holds one of the cores.

CPU is sampled from /proc between the mission's first and last tick, so the workers' start-up
(imports, connecting) is left out; memory is the peak resident set of the sensor processes, and
the memory per sensor is the slope of that total against n (the interpreters' share drops out).
"""

from __future__ import annotations

import asyncio
import contextlib
import subprocess
import sys
import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from coopsense.agents.fusion import STREAM
from coopsense.broker_sim import metrics
from coopsense.broker_sim.field import cell_centres, field_values
from coopsense.cli.bench.fits import linear_slope, power_law_exponent
from coopsense.cli.bench.procs import ProcSampler, reference_cpu_per_sensor_tick, swarm_marker
from coopsense.cli.bench.reference import scaled_scenario
from coopsense.cli.mission.orchestrate import run_emulated
from coopsense.cli.mission.realtime_held import LATE_LIMIT, OVERRUN_LIMIT
from coopsense.cli.mission.supervisor import MissionFailedError
from coopsense.protocol.scenario import Scenario

HOLDS_RATE = 0.95  # the world's achieved tick rate, of its target
HOLDS_MAP = 1.01  # the worst streaming map's RMSE over the centre's, after the quiet ticks


def _one(n: int, ticks: int, procs: int | None, cells_per_axis: int) -> dict[str, Any]:
    base = scaled_scenario(n, cells_per_axis).model_dump()
    sc = Scenario.model_validate(
        {
            **base,
            "ticks": ticks,
            # the last third without sensing: the maps settle, and are compared then
            "consensus": {**base["consensus"], "quiet_ticks": ticks // 3},
            "emulator": {"timing": "realtime", "tick_rate": 10.0, "start_timeout": 300.0},
        }
    )
    swarm = f"bench-rt-{n}"
    window: list[float] = []  # wall time of the first tick, then of the last

    def on_tick(tick: int, total: int) -> None:
        if (tick >= 1 and not window) or tick >= total:
            window.append(time.monotonic())

    with ProcSampler(swarm_marker(swarm)) as seen:
        try:
            result = asyncio.run(run_emulated(sc, procs=procs, swarm=swarm, progress=on_tick))
        except MissionFailedError as err:  # a size too large to finish is a result too
            return {"sensors": n, "cells": sc.grid.n_cells, "failed": str(err), "holds": False}
    seconds = window[-1] - window[0] if len(window) > 1 else 0.0
    cpu = seen.cpu_between(window[0], window[-1]) if seconds > 0 else 0.0
    sensor_ticks = n * seconds / sc.emulator.tick_seconds
    held = result.realtime()
    truth = field_values(sc.field, cell_centres(sc.grid))
    observed = result.centralized_confidence > 0
    bar = metrics.map_rmse(result.centralized, truth, observed)
    alive = result.alive_at_end
    ratio = metrics.map_rmse(result.maps[STREAM][alive], truth, observed) / bar
    rate = result.ticks_per_second
    overrun = held["phase_overrun_fraction"]
    worst = float(np.max(ratio)) if len(alive) else None
    reference = reference_cpu_per_sensor_tick(sc, ticks)
    emulator = 1000 * cpu / sensor_ticks if sensor_ticks > 0 else 0.0
    parts = {
        "holds_late": held["late_frame_fraction"] < LATE_LIMIT,
        "holds_overrun": overrun < OVERRUN_LIMIT,
        "holds_skipped": held["skipped_tick_fraction"] == 0,
        "holds_map": worst is not None and worst <= HOLDS_MAP,
        "holds_rate": rate >= HOLDS_RATE * sc.emulator.tick_rate,
    }
    return {
        "sensors": n,
        "cells": sc.grid.n_cells,
        "target_ticks_per_s": sc.emulator.tick_rate,
        "achieved_ticks_per_s": rate,
        "phases_overrun": overrun,
        "frames_late": held["late_frame_fraction"],
        "ticks_skipped": held["skipped_tick_fraction"],
        "stream_rmse_over_centre_worst": worst,
        "books": result.mass_error(),
        "sensor_processes": result.procs,
        "workers_cpu_cores": cpu / seconds if seconds > 0 else 0.0,
        "cpu_ms_per_sensor_tick": emulator,
        "reference_cpu_ms_per_sensor_tick": reference,
        "over_reference": emulator / reference if reference > 0 else None,
        "sensor_procs_rss_mib": seen.sensor_rss_mib,
        **parts,
        "holds": all(parts.values()),
    }


@contextlib.contextmanager
def _hogging(on: bool) -> Iterator[None]:
    """A busy loop on one core for the block's duration (when `on`): an overloaded machine."""
    if not on:
        yield
        return
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        yield
    finally:
        hog.kill()
        hog.wait()


def bench_realtime(
    sizes: tuple[int, ...] = (10, 20, 40, 80, 120, 160, 200),
    ticks: int = 60,
    procs: int | None = None,
    cells_per_axis: int = 25,
    *,
    hog: bool = False,
) -> dict[str, Any]:
    """The curve of n against the wall clock (see the module docstring); with `hog`, a busy
    loop holds one core all along."""
    rows = []
    for n in sizes:
        with _hogging(hog):
            rows.append(_one(n, ticks, procs, cells_per_axis))
        print(f"bench realtime: {rows[-1]}", file=sys.stderr, flush=True)
    done = [r for r in rows if "failed" not in r]
    held = [r["sensors"] for r in done if r["holds"]]
    ns = [float(r["sensors"]) for r in done]
    cpu = [r["workers_cpu_cores"] for r in done]
    return {
        "curve": rows,
        "largest_holding_real_time": max(held, default=0),
        "target_sensors": 200,
        "hogged_core": hog,
        "rss_mib_per_sensor": linear_slope(ns, [r["sensor_procs_rss_mib"] for r in done]),
        "workers_cpu_growth_exponent": power_law_exponent(ns, cpu)
        if len(ns) > 1 and min(cpu) > 0
        else 0.0,
    }
