"""Benchmark of the reference simulation: wall time and peak memory against n and cells.

Three tables:

- the default mission (the paper's), whole: with the streaming filter alone (the maps a user
  gets by default; target 3 s on a 2-core machine), without per-tick metrics, and with every
  map (target 6 s);
- the scaling grid: for each n and grid, `ticks` ticks of the paper scenario grown to n
  sensors (`scaled_scenario`: the area's side grows as sqrt(n / 20), so the flock's density
  and the path's line spacing stay the paper's) with the streaming filter alone: ms per tick,
  peak memory, and the whole mission's length in ticks with the time it would take at that
  pace (an estimate: the first ticks are not the mission's average);
- the targets of the scaling issue, each run as asked: 40 sensors x 1,681 cells whole (stream
  alone, target 30 s; every map, target 60 s), 200 x 10,000 for 100 ticks (30 s, 2 GiB), and
  1,000 x 10,000 for 20 ticks (reported).

Every run is a process of its own (spawned), so its memory figure is that process's peak
resident set (`ru_maxrss`), the interpreter and numpy included, and one run's garbage does not
weigh on the next.
"""

from __future__ import annotations

import multiprocessing
import resource
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from coopsense.agents.coverage import mission_ticks
from coopsense.broker_sim import flock_table
from coopsense.broker_sim.reference import run_reference
from coopsense.cli.bench.fits import power_law_exponent
from coopsense.protocol.scenario import FILTERS, Scenario

SIZES = (10, 20, 40, 100, 200)
CELLS = (25, 50, 100)  # cells per axis
STREAM_ALONE = ("stream",)


def scaled_scenario(n: int, cells_per_axis: int) -> Scenario:
    """The paper scenario grown to n sensors (`broker_sim.flock_table.scaled_scenario`: the
    area's side grows as sqrt(n / 20)) on a grid of `cells_per_axis` cells a side."""
    return flock_table.scaled_scenario(n, cells_per_axis=cells_per_axis)


def _run(spec: tuple[str, int | None, int, tuple[str, ...]]) -> dict[str, float]:
    """In a fresh process: run the scenario (JSON) for `ticks` (None: whole), timed."""
    scenario_json, ticks, metrics_every, filters = spec
    sc = Scenario.model_validate_json(scenario_json)
    start = time.perf_counter()
    result = run_reference(sc, ticks=ticks, metrics_every=metrics_every, filters=filters)
    seconds = time.perf_counter() - start
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    return {"seconds": seconds, "ticks": result.ticks, "peak_mib": peak_kib / 1024}


def measured(
    sc: Scenario, ticks: int | None, filters: tuple[str, ...], metrics_every: int = 0
) -> dict[str, float]:
    """`_run` in a process of its own: seconds, ticks run and peak resident MiB."""
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=1, mp_context=context) as pool:
        spec = (sc.model_dump_json(), ticks, metrics_every, filters)
        return pool.submit(_run, spec).result()


def bench_reference(
    sizes: tuple[int, ...] = SIZES, cells: tuple[int, ...] = CELLS, ticks: int = 20
) -> dict[str, Any]:
    """Figures of the default mission, of the scaling grid and of the targets (rows)."""
    return {
        "default_mission": _default_mission(),
        "scaling": (rows := _scaling(sizes, cells, ticks)),
        "growth": _growth(rows),
        "targets": _targets(),
    }


def _default_mission() -> list[dict[str, Any]]:
    paper = Scenario()
    runs = [
        ("stream alone, metrics every tick", STREAM_ALONE, 1, 3.0),
        ("stream alone, no metrics", STREAM_ALONE, 0, 3.0),
        ("every map, metrics every tick", FILTERS, 1, 6.0),
    ]
    rows = []
    for what, filters, every, target in runs:
        got = measured(paper, None, filters, every)
        rows.append({"run": what, **got, "target_s": target, "met": got["seconds"] <= target})
    return rows


def _scaling(sizes: tuple[int, ...], cells: tuple[int, ...], ticks: int) -> list[dict[str, Any]]:
    rows = []
    for n in sizes:
        for side in cells:
            sc = scaled_scenario(n, side)
            got = measured(sc, ticks, STREAM_ALONE)
            per_tick = got["seconds"] / got["ticks"]
            whole = mission_ticks(sc)
            rows.append(
                {
                    "sensors": n,
                    "cells": side * side,
                    "ticks": int(got["ticks"]),
                    "ms_per_tick": 1e3 * per_tick,
                    "peak_mib": got["peak_mib"],
                    "mission_ticks": whole,
                    "mission_s_at_this_pace": per_tick * whole,
                }
            )
    return rows


def _growth(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """How time per tick and memory grow with n (cells fixed) and with cells (n fixed)."""
    growth = []
    for key, fixed, varying in (("sensors", "cells", "n"), ("cells", "sensors", "cells")):
        for value in sorted({r[fixed] for r in rows}):
            sub = sorted((r for r in rows if r[fixed] == value), key=lambda r: r[key])
            if len(sub) < 2:
                continue
            xs = [float(r[key]) for r in sub]
            growth.append(
                {
                    "grows_with": varying,
                    f"at_{fixed}": value,
                    "time_exponent": power_law_exponent(xs, [r["ms_per_tick"] for r in sub]),
                    "memory_exponent": power_law_exponent(xs, [r["peak_mib"] for r in sub]),
                }
            )
    return growth


def _targets() -> list[dict[str, Any]]:
    area = {"x_min": -10, "x_max": 10, "y_min": -10, "y_max": 10, "cells_x": 41, "cells_y": 41}
    forty = Scenario.model_validate(  # the mission a user tried: 40 sensors on [-10, 10]^2
        {"sensors": {"count": 40, "start_corner": (-10.0, -10.0)}, "grid": area}
    )
    wide = scaled_scenario(200, 100)
    widest = scaled_scenario(1000, 100)
    runs: list[tuple[str, Scenario, int | None, tuple[str, ...], float | None, float | None]] = [
        ("40 x 1681, whole mission, stream alone", forty, None, STREAM_ALONE, 30.0, None),
        ("40 x 1681, whole mission, every map", forty, None, FILTERS, 60.0, None),
        ("200 x 10000, 100 ticks, stream alone", wide, 100, STREAM_ALONE, 30.0, 2048.0),
        ("1000 x 10000, 20 ticks, stream alone", widest, 20, STREAM_ALONE, None, None),
    ]
    rows = []
    for what, sc, ticks, filters, seconds, mib in runs:
        got = measured(sc, ticks, filters)
        met = (seconds is None or got["seconds"] <= seconds) and (
            mib is None or got["peak_mib"] <= mib
        )
        rows.append(
            {
                "run": what,
                **got,
                "target_s": seconds if seconds is not None else "-",
                "target_mib": mib if mib is not None else "-",
                "met": met if (seconds, mib) != (None, None) else "-",
            }
        )
    return rows
