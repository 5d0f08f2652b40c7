"""Benchmark of a filter through the interface: what running our filters as a user's costs.

Each of our built-in filters also runs as a user's filter would (`agents/interface_*.py`,
entry points `*_via_interface`); this times, in CPU milliseconds per tick of this process, the
paper scenario (with 10% Bernoulli loss, so that links come and go) running the built-in
alone and the built-in with its interface copy beside it, alternated `rounds` times: in the
sans-IO twin of the emulator (`broker_sim.lockstep`, every frame encoded, parsed and checked
by every receiver) and in the reference (vectorised built-in, per-sensor Python copy). The
difference is what the copy costs: its own arithmetic, and its section built, checked and
handed out. The medians are reported; the copy's map equalling the built-in's is the tests'
business (`tests/agents/test_interface_*.py`), not this benchmark's.
"""

from __future__ import annotations

import statistics
import time
from typing import Any

from coopsense.broker_sim.lockstep import run_lockstep_inprocess
from coopsense.broker_sim.reference import run_reference
from coopsense.protocol.scenario import Scenario

# the built-in filter each entry point copies, by the filter `consensus.maps` names
COPIES = {
    "stream": "stream_via_interface",
    "ratio": "ratio_via_interface",
    "design2": "design2_via_interface",
}


def _scenario(built_in: str, users: list[str]) -> Scenario:
    return Scenario.model_validate(
        {
            "radio": {"loss": {"model": "bernoulli", "p": 0.1}},
            "consensus": {"maps": [built_in], "user_filters": users},
        }
    )


def _ms_per_tick(scenario: Scenario, ticks: int, *, lockstep: bool) -> float:
    started = time.process_time()
    if lockstep:
        run_lockstep_inprocess(scenario, ticks)
    else:
        run_reference(scenario, with_loss=True, metrics_every=0, ticks=ticks)
    return 1000.0 * (time.process_time() - started) / ticks


def bench_filters(ticks: int, rounds: int) -> list[dict[str, Any]]:
    """One row per built-in: ms per tick alone and with its copy, in each simulation."""
    rows = []
    for built_in, copy in COPIES.items():
        row: dict[str, Any] = {"filter": built_in, "copy": copy, "ticks": ticks}
        for lockstep, where in ((True, "lockstep"), (False, "reference")):
            alone, both = [], []
            for _ in range(rounds):
                alone.append(_ms_per_tick(_scenario(built_in, []), ticks, lockstep=lockstep))
                both.append(_ms_per_tick(_scenario(built_in, [copy]), ticks, lockstep=lockstep))
            row[f"{where}_ms_alone"] = statistics.median(alone)
            row[f"{where}_ms_with_copy"] = statistics.median(both)
            row[f"{where}_copy_ms"] = row[f"{where}_ms_with_copy"] - row[f"{where}_ms_alone"]
        rows.append(row)
    return rows
