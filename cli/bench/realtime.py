"""Benchmark of the real-time emulator: the largest swarm that holds the wall clock.

For each swarm size n it runs `ticks` real-time ticks at `emulator.tick_rate` (10 ticks/s at
time scale 1) over Zenoh, on the paper scenario grown to n sensors (`scaled_scenario`, the grid
kept at `cells_per_axis` squared), and reports the achieved tick rate, the share of phases that
ended late because their process was too busy, the share of frames that came too late for their
round, the share of ticks sensors skipped to catch up, the CPU all worker processes (world,
radio, fusion centre and sensors) used and its cost per sensor tick, and the sensor processes'
resident memory; and, after the mission's last third without sensing, how far the worst
sensor's streaming map is from the fusion centre's (RMSE over the centre's) and the swarm's
books. A size holds real time when the world kept at least 95% of its rate, fewer than 5% of
the sensors' phases overran and fewer than 5% of their ticks were skipped. `hog` runs it on an
overloaded machine: a busy loop holds one of the cores.

CPU is sampled from /proc between the mission's first and last tick, so the workers' start-up
(imports, connecting) is left out; memory is the peak resident set of the sensor processes, and
the memory per sensor is the slope of that total against n (the interpreters' share drops out).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from coopsense.agents.fusion import STREAM
from coopsense.broker_sim import metrics
from coopsense.broker_sim.field import cell_centres, field_values
from coopsense.cli.bench.fits import linear_slope, power_law_exponent
from coopsense.cli.bench.reference import scaled_scenario
from coopsense.cli.mission.orchestrate import run_emulated
from coopsense.cli.mission.supervisor import MissionFailedError
from coopsense.protocol.scenario import Scenario

HOLDS_RATE = 0.95
HOLDS_OVERRUN = 0.05
HOLDS_SKIPPED = 0.05


class _ProcSampler:
    """Samples /proc for the worker processes whose command line names the swarm: each one's
    peak resident memory, and the CPU time of all of them over time."""

    def __init__(self, marker: str) -> None:
        self.marker = marker.encode()
        self.peak: dict[int, int] = {}
        self.sensor_pids: set[int] = set()
        self.cpu: list[tuple[float, float]] = []  # (monotonic time, CPU seconds of all)
        self._hz = os.sysconf("SC_CLK_TCK")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> _ProcSampler:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        while not self._stop.wait(0.2):
            total = 0.0
            for proc in Path("/proc").iterdir():
                if proc.name.isdigit():
                    with contextlib.suppress(OSError, ValueError, IndexError):
                        total += self._sample(proc)
            self.cpu.append((time.monotonic(), total))

    def _sample(self, proc: Path) -> float:
        cmd = (proc / "cmdline").read_bytes()
        if self.marker not in cmd:
            return 0.0
        pid = int(proc.name)
        if b"\0agents\0" in cmd:
            self.sensor_pids.add(pid)
        for line in (proc / "status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                self.peak[pid] = max(self.peak.get(pid, 0), int(line.split()[1]) * 1024)
        fields = (proc / "stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / self._hz  # utime + stime

    def cpu_between(self, start: float, end: float) -> float:
        """CPU seconds all workers used from `start` to `end` (nearest samples inside)."""
        inside = [c for t, c in self.cpu if start <= t <= end]
        return inside[-1] - inside[0] if len(inside) > 1 else 0.0

    @property
    def sensor_rss_mib(self) -> float:
        return sum(v for pid, v in self.peak.items() if pid in self.sensor_pids) / 2**20


def _one(n: int, ticks: int, procs: int, cells_per_axis: int) -> dict[str, Any]:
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

    with _ProcSampler(f"--swarm\0{swarm}\0") as seen:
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
    return {
        "sensors": n,
        "cells": sc.grid.n_cells,
        "target_ticks_per_s": sc.emulator.tick_rate,
        "achieved_ticks_per_s": rate,
        "phases_overrun": overrun,
        "frames_late": held["late_frame_fraction"],
        "ticks_skipped": held["skipped_tick_fraction"],
        "stream_rmse_over_centre_worst": float(np.max(ratio)) if len(alive) else None,
        "books": result.mass_error(),
        "workers_cpu_cores": cpu / seconds if seconds > 0 else 0.0,
        "cpu_ms_per_sensor_tick": 1000 * cpu / sensor_ticks if sensor_ticks > 0 else 0.0,
        "sensor_procs_rss_mib": seen.sensor_rss_mib,
        "holds": rate >= HOLDS_RATE * sc.emulator.tick_rate
        and overrun < HOLDS_OVERRUN
        and held["skipped_tick_fraction"] < HOLDS_SKIPPED,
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
    procs: int = 2,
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
