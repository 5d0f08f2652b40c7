"""Benchmark of the flock for any n: the flock table (`broker_sim.flock_table`) on whole
missions, or (`short`) on their first passes, each row timed and with its targets' verdict."""

from __future__ import annotations

import time
from dataclasses import asdict
from typing import Any

from coopsense.broker_sim.flock_table import TABLE_N, flock_table


def bench_flock(*, short: bool = False) -> list[dict[str, Any]]:
    """One row per (n, dims), n in 10, 20, 40, 100, 200, in 2-D and 3-D."""
    rows: list[dict[str, Any]] = []
    table = flock_table(TABLE_N, (2, 3), short=short)
    while True:
        start = time.perf_counter()
        row = next(table, None)
        if row is None:
            return rows
        failures = row.failures
        rows.append(
            {
                **asdict(row),
                "seconds": time.perf_counter() - start,
                "targets": "; ".join(failures) if failures else "met",
            }
        )
