"""The paper's mission in the reference simulation (for `coopsense reproduce`): every filter runs,
fig 6's snapshots are taken as it goes, and the errors and swarm metrics come out as JSON values.

Algorithm 1 of the paper is CF1 design 2 (the design the paper found faster) with CF2 and the
weighted-average update (`design2-weighted`); its normal-average counterpart is
`design2-normal`. Maps shown are those of one sensor (SHOWN_SENSOR); the metrics give the
per-sensor mean and worst over all sensors.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.coverage import mission_ticks
from coopsense.broker_sim import metrics
from coopsense.broker_sim.reference import ReferenceResult, ReferenceSimulation
from coopsense.cli.reports.summary import (
    CENTRALIZED,
    map_stats,
    none_if_not_finite,
)
from coopsense.protocol.scenario import FILTERS, Scenario

FloatArray = NDArray[np.float64]

SHOWN_SENSOR = 0


PAPER_VARIANT = "design2-weighted"


NORMAL_VARIANT = "design2-normal"


# Fractions of the mission at which fig 6 takes its snapshots.
SNAPSHOT_FRACTIONS = (0.25, 0.5, 0.75, 1.0)


# Tracking error is measured once the flock has formed behind the leader.
TRACKING_SETTLE_TICKS = 100


def run_mission(
    scenario: Scenario, progress: Callable[[int, int], None]
) -> tuple[ReferenceResult, list[tuple[int, FloatArray]], float]:
    """The reference mission, with fig 6's snapshots of the map being built, and its wall time.

    This is `run_reference(scenario, progress=...)` spelled out, so that the progress callback
    can see the simulation and copy the shown sensor's map at the snapshot ticks. Every filter
    runs, whatever the scenario's `consensus.maps`: the paper's figures compare them.
    """
    sim = ReferenceSimulation(scenario, filters=FILTERS)
    total = mission_ticks(scenario)
    wanted = {max(1, round(total * f)) for f in SNAPSHOT_FRACTIONS}
    snapshots: list[tuple[int, FloatArray]] = []

    def on_tick(done: int, of: int) -> None:
        progress(done, of)
        if done in wanted:
            snapshots.append((done, sim.maps()[PAPER_VARIANT][SHOWN_SENSOR].copy()))

    start = time.perf_counter()
    result = sim.run(progress=on_tick)
    return result, snapshots, time.perf_counter() - start


def mission_metrics(result: ReferenceResult) -> dict[str, Any]:
    """Per-variant map errors and the swarm's metrics (DESIGN.md §3.9) of one mission."""
    truth, observed = result.truth, result.observed
    bar = (
        float(metrics.map_rmse(result.centralized, truth, observed)),
        float(metrics.max_error(result.centralized, truth, observed)),
    )
    variants = {v: map_stats(m, truth, observed, bar) for v, m in result.maps.items()}
    variants[CENTRALIZED] = map_stats(result.centralized, truth, observed, bar)
    rec = result.metrics
    settled = [
        e for t, e in zip(rec.tick, rec.tracking_error, strict=True) if t >= TRACKING_SETTLE_TICKS
    ]
    swarm = {
        "coverage": metrics.coverage(observed),
        "min_inter_sensor_distance": min(rec.min_distance, default=math.inf),
        "min_largest_component_fraction": min(rec.largest_component, default=math.nan),
        "min_algebraic_connectivity": min(rec.algebraic_connectivity, default=math.nan),
        "final_lattice_energy": rec.lattice_energy[-1] if rec.lattice_energy else math.nan,
        f"max_tracking_error_after_{TRACKING_SETTLE_TICKS}_ticks": max(settled, default=math.nan),
    }
    return {"variants": variants, "swarm": {k: none_if_not_finite(v) for k, v in swarm.items()}}
