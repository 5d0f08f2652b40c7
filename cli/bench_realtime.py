"""Benchmark of the real-time emulator: the largest swarm that holds the wall clock.

For each swarm size n it runs `ticks` real-time ticks at `emulator.tick_rate` (10 ticks/s at
time scale 1) over Zenoh, on the paper scenario grown to n sensors (`scaled_scenario`, the grid
kept at `cells_per_axis` squared), and reports the achieved tick rate, the share of phases that
ended late because their process was too busy, the share of frames that came too late for their
round, the CPU the worker processes used per sensor (as a share of one core) and their resident
memory. A size holds real time when the world kept at least 95% of its rate and fewer than 5% of
the sensors' phases overran.

CPU is read from the kernel's accounting of the reaped workers (RUSAGE_CHILDREN); memory is the
peak resident set of the sensor processes, sampled from /proc while the mission runs, and the
memory per sensor is the slope of that total against n (the interpreters' own share drops out).
"""

from __future__ import annotations

import asyncio
import contextlib
import resource
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np

from agents.fusion import STREAM
from broker_sim.field import cell_centres, field_values
from cli.bench_reference import _slope, scaled_scenario
from cli.orchestrate import EmulatorResult, MissionFailedError, run_emulated
from protocol.scenario import Scenario

HOLDS_RATE = 0.95
HOLDS_OVERRUN = 0.05


class _RssSampler:
    """Peak summed resident memory of the processes whose command line names the swarm."""

    def __init__(self, marker: str, role: str) -> None:
        self.marker, self.role = marker.encode(), role.encode()
        self.peak: dict[int, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> _RssSampler:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        while not self._stop.wait(0.25):
            for proc in Path("/proc").iterdir():
                if not proc.name.isdigit():
                    continue
                with contextlib.suppress(OSError):
                    cmd = (proc / "cmdline").read_bytes()
                    if self.marker not in cmd or self.role not in cmd:
                        continue
                    for line in (proc / "status").read_text().splitlines():
                        if line.startswith("VmRSS:"):
                            rss = int(line.split()[1]) * 1024
                            pid = int(proc.name)
                            self.peak[pid] = max(self.peak.get(pid, 0), rss)

    @property
    def total_mib(self) -> float:
        return sum(self.peak.values()) / 2**20


def _cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _stream_ratio(result: EmulatorResult) -> float:
    """The worst sensor's stream-map RMSE over the fusion centre's."""
    sc = result.scenario
    truth = field_values(sc.field, cell_centres(sc.grid))
    seen = result.centralized_confidence > 0
    maps = np.where(np.isnan(result.maps[STREAM]), 0.0, result.maps[STREAM])
    mine = np.sqrt(np.mean((maps[:, seen] - truth[seen]) ** 2, axis=1))
    centre = np.sqrt(np.mean((result.centralized[seen] - truth[seen]) ** 2))
    return float(mine.max() / centre)


def _one(n: int, ticks: int, procs: int, cells_per_axis: int) -> dict[str, Any]:
    base = scaled_scenario(n, cells_per_axis)
    sc = Scenario.model_validate(
        {
            **base.model_dump(),
            "ticks": ticks,
            "emulator": {"timing": "realtime", "tick_rate": 10.0, "start_timeout": 300.0},
        }
    )
    swarm = f"bench-rt-{n}"
    cpu_before = _cpu_seconds()
    with _RssSampler(f"--swarm\0{swarm}\0", "\0agents\0") as rss:
        try:
            result = asyncio.run(run_emulated(sc, procs=procs, swarm=swarm))
        except MissionFailedError as err:  # a size too large to finish is a result too
            return {"sensors": n, "cells": sc.grid.n_cells, "failed": str(err), "holds": False}
    cpu = _cpu_seconds() - cpu_before
    phases = n * result.ticks * (sc.consensus.iterations + 1)
    count = {
        k: sum(c.get(k, 0) for c in result.sensor_counts)
        for k in ("phase-overrun", "stale-frame", "frames-in")
    }
    rate = result.ticks_per_second
    overrun = count["phase-overrun"] / phases
    return {
        "sensors": n,
        "cells": sc.grid.n_cells,
        "target_ticks_per_s": sc.emulator.tick_rate,
        "achieved_ticks_per_s": rate,
        "phases_overrun": overrun,
        "frames_late": count["stale-frame"] / max(1, count["stale-frame"] + count["frames-in"]),
        "cpu_core_share_per_sensor": cpu / result.wall_seconds / n,
        "cpu_ms_per_sensor_tick": 1000 * cpu / (n * result.ticks),
        "sensor_procs_rss_mib": rss.total_mib,
        "worst_stream_over_centre": _stream_ratio(result),
        "holds": rate >= HOLDS_RATE * sc.emulator.tick_rate and overrun < HOLDS_OVERRUN,
    }


def bench_realtime(
    sizes: tuple[int, ...] = (10, 20, 40, 80, 120, 160, 200),
    ticks: int = 60,
    procs: int = 2,
    cells_per_axis: int = 25,
) -> dict[str, Any]:
    rows = []
    for n in sizes:
        rows.append(_one(n, ticks, procs, cells_per_axis))
        print(f"bench realtime: {rows[-1]}", file=sys.stderr, flush=True)
    done = [r for r in rows if "failed" not in r]
    held = [r["sensors"] for r in done if r["holds"]]
    ns = [float(r["sensors"]) for r in done]
    cpu = [r["cpu_ms_per_sensor_tick"] * r["sensors"] for r in done]
    return {
        "curve": rows,
        "largest_holding_real_time": max(held, default=0),
        "target_sensors": 200,
        "rss_mib_per_sensor": _slope_linear(ns, [r["sensor_procs_rss_mib"] for r in done]),
        "cpu_growth_exponent": _slope(ns, cpu) if len(ns) > 1 else 0.0,
    }


def _slope_linear(xs: list[float], ys: list[float]) -> float:
    """Least-squares slope of y against x."""
    if len(xs) < 2:
        return 0.0
    return float(np.polyfit(np.array(xs), np.array(ys), 1)[0])
