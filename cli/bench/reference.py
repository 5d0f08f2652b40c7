"""Benchmark of the reference simulation: wall time and peak memory against n and cells.

The default mission is timed with the maps a user gets by default (the streaming filter alone)
and with every map; the scaling grid runs the per-tick filters only (the streaming filter's
per-link state is dense in the reference, which the scaling issue takes on).

The default mission is timed whole (the target is 3 s on a 2-core machine). The scaling grid
runs `ticks` ticks for each n and grid size, on an area scaled so that the flock's density and
the path's line spacing stay those of the paper scenario; memory is tracemalloc's peak (numpy
reports its buffers to tracemalloc), which excludes the interpreter itself.
"""

from __future__ import annotations

import math
import time
import tracemalloc
from typing import Any

from coopsense.broker_sim.reference import run_reference
from coopsense.cli.bench.fits import power_law_exponent
from coopsense.protocol.scenario import Scenario

PER_TICK = ("ratio", "design1", "design2")  # every filter but the streaming one


def _timed(
    scenario: Scenario,
    ticks: int | None,
    metrics_every: int,
    filters: tuple[str, ...] | None = None,
) -> tuple[float, int]:
    start = time.perf_counter()
    result = run_reference(scenario, ticks=ticks, metrics_every=metrics_every, filters=filters)
    return time.perf_counter() - start, result.ticks


def _peak_mib(scenario: Scenario, ticks: int, metrics_every: int) -> float:
    """Peak traced memory of a short run (tracing slows numpy down, so it is not timed)."""
    tracemalloc.start()
    try:
        run_reference(scenario, ticks=ticks, metrics_every=metrics_every, filters=PER_TICK)
        return tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


def scaled_scenario(n: int, cells_per_axis: int) -> Scenario:
    """The paper scenario grown to n sensors: the area's side grows as sqrt(n / 20)."""
    half = 6.0 * math.sqrt(n / 20.0)
    return Scenario.model_validate(
        {
            "sensors": {"count": n, "start_corner": (-half, -half)},
            "grid": {
                "x_min": -half,
                "x_max": half,
                "y_min": -half,
                "y_max": half,
                "cells_x": cells_per_axis,
                "cells_y": cells_per_axis,
            },
        }
    )


def bench_reference(
    sizes: tuple[int, ...] = (20, 100, 500),
    cells: tuple[int, ...] = (25, 50, 100),
    ticks: int = 40,
) -> dict[str, Any]:
    """Figures of the default mission and of the scaling grid (rows of dicts)."""
    whole, whole_ticks = _timed(Scenario(), None, 1)
    bare, _ = _timed(Scenario(), None, 0)
    every, _ = _timed(Scenario(), None, 1, ("stream", *PER_TICK))
    rows = []
    for n in sizes:
        for side in cells:
            sc = scaled_scenario(n, side)
            seconds, done = _timed(sc, ticks, 0, PER_TICK)
            rows.append(
                {
                    "sensors": n,
                    "cells": side * side,
                    "ticks": done,
                    "ms_per_tick": 1e3 * seconds / done,
                    "peak_mib": _peak_mib(sc, 5, 0),
                }
            )
    growth = []
    for key, fixed, varying in (("sensors", "cells", "n"), ("cells", "sensors", "cells")):
        for value in sorted({r[fixed] for r in rows}):
            sub = sorted((r for r in rows if r[fixed] == value), key=lambda r: r[key])
            xs = [float(r[key]) for r in sub]
            growth.append(
                {
                    "grows_with": varying,
                    f"at_{fixed}": value,
                    "time_exponent": power_law_exponent(xs, [r["ms_per_tick"] for r in sub]),
                    "memory_exponent": power_law_exponent(xs, [r["peak_mib"] for r in sub]),
                }
            )
    return {
        "default_mission": {
            "ticks": whole_ticks,
            "seconds_with_metrics": whole,
            "seconds_without_metrics": bare,
            "seconds_with_every_map": every,
            "peak_mib_first_50_ticks": _peak_mib(Scenario(), 50, 1),
            "target_seconds": 3.0,
        },
        "scaling": rows,
        "growth": growth,
    }
