"""Benchmark of `coopsense sweep`: N seeds of the paper mission with every filter, on one
worker process and on `workers`, with the speed-up and the machine's load.

Each way runs the same missions through the sweep's own pool (`cli.sweep.local`), the many
workers first; the outcomes of the two must be equal to the bit (but for their seconds), which
it reports too. The load average before and after says how shared the machine was.
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import time
from typing import Any

from coopsense.cli.sweep.grid import Plan, plan_missions
from coopsense.cli.sweep.local import LocalPool
from coopsense.cli.sweep.mission import Outcome
from coopsense.protocol.scenario import FILTERS, Scenario


def _run(plan: Plan, workers: int) -> tuple[float, dict[int, Outcome]]:
    missions = plan_missions(plan)
    start = time.perf_counter()
    runs = LocalPool(workers)(missions)
    try:
        outcomes = {o.mission: o for o in runs}
    finally:
        runs.close()
    return time.perf_counter() - start, outcomes


def bench_sweep(seeds: int, workers: int) -> dict[str, Any]:
    """The sweep of `seeds` paper missions on `workers` processes and on one."""
    plan = Plan(Scenario(), seeds=tuple(range(seeds)), filters=FILTERS)
    load_before = os.getloadavg()[0]
    rows, results = [], []
    for count in dict.fromkeys((workers, 1)):
        wall, outcomes = _run(plan, count)
        results.append(outcomes)
        rows.append(
            {
                "workers": count,
                "missions": len(outcomes),
                "failed": sum(o.error is not None for o in outcomes.values()),
                "wall_s": wall,
                "mission_s_median": statistics.median(o.seconds for o in outcomes.values()),
            }
        )
    untimed = [{k: dataclasses.replace(o, seconds=0.0) for k, o in r.items()} for r in results]
    return {
        "runs": rows,
        "speedup": rows[-1]["wall_s"] / rows[0]["wall_s"],
        "same_outcomes": all(u == untimed[0] for u in untimed),
        "load_1min_before": load_before,
        "load_1min_after": os.getloadavg()[0],
    }
