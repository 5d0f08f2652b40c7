"""Benchmark of the channel: how the maps degrade with what each receiver's air carries.

(`one_run` also bounds the stream's frames, for `bench budget`. A row's frame figures are of
the stream filter's part of its round frames: the share cut to the budget and over it, and
their mean and largest sizes.)

In the reference (which loses to the channel the frames the emulator's radio loses,
DESIGN.md §4.5), without loss, at 10 ticks a second: the paper mission, whole, and the large
grid of `bench traffic` (100 sensors on a 100 x 100 grid) for `large_ticks` ticks of which the
last `quiet` have sensing off, each at channel capacities of 31.25 kB/s (IEEE 802.15.4's 250
kbit/s), 250 kB/s, 1.25 MB/s and unlimited. Per run: the share of deliveries lost to the
channel, and each filter's map RMSE over the centralized map's (both against the truth,
the mean over the sensors) at the end and averaged over the mission's ticks: the streaming
filter, and the per-tick ratio filter beside it, which sends whole maps every round.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from coopsense.agents.fusion import STREAM
from coopsense.broker_sim import metrics
from coopsense.broker_sim.channel import phase_bytes
from coopsense.broker_sim.reference import run_reference
from coopsense.cli.bench.traffic import large_grid
from coopsense.protocol.scenario import Scenario

CAPACITIES: tuple[float | None, ...] = (31_250.0, 250_000.0, 1_250_000.0, None)
RATIO = "ratio-weighted"
_EVERY = 10  # ticks between the over-the-mission samples


def with_channel(
    scenario: Scenario, capacity: float | None, frame_bytes: int | None = None
) -> Scenario:
    """The scenario with both filters running, its channel bounded at `capacity` and the
    stream's frames at `frame_bytes`."""
    data = scenario.model_dump(mode="json")
    data["consensus"]["maps"] = [STREAM, "ratio"]
    data["consensus"]["frame_bytes"] = frame_bytes
    data["radio"]["channel"] = {"capacity": capacity}
    return Scenario.model_validate(data)


def one_run(
    name: str, scenario: Scenario, capacity: float | None, frame_bytes: int | None = None
) -> dict[str, Any]:
    sc = with_channel(scenario, capacity, frame_bytes)
    ref = run_reference(sc, metrics_every=_EVERY)
    truth, observed = ref.truth, ref.observed
    centre = float(metrics.map_rmse(ref.centralized, truth, observed))
    frames = max(ref.frames_sent, 1)
    rounds = ref.ticks * sc.consensus.iterations * sc.sensors.count  # round frames sent
    row: dict[str, Any] = {
        "mission": name,
        "capacity_B_per_s": "unlimited" if capacity is None else capacity,
        "frame_bytes": "unbounded" if frame_bytes is None else frame_bytes,
        "phase_bytes": phase_bytes(sc) or float("inf"),
        "lost_to_channel": ref.frames_lost_to_channel / frames,
        "cut": ref.frames_cut / rounds,
        "over_budget": ref.frames_over_budget / rounds,
        "mean_frame_B": ref.stream_bytes / rounds,
        "largest_frame_B": ref.largest_frame_bytes,
    }
    for label, key in (("stream", STREAM), ("ratio", RATIO)):
        end = np.mean(metrics.map_rmse(ref.maps[key], truth, observed)) / centre
        over = [
            float(np.mean(r)) / c
            for r, c in zip(ref.metrics.rmse[key], ref.metrics.centralized_rmse, strict=True)
            if c > 0
        ]
        row[f"{label}_over_centre_end"] = float(end)
        row[f"{label}_over_centre_mission"] = float(np.mean(over)) if over else float("nan")
    return row


def bench_channel(large_ticks: int = 300, quiet: int = 40) -> list[dict[str, Any]]:
    """One row per (mission, capacity)."""
    missions = {"paper": Scenario(), "100 sensors, 100x100": large_grid(large_ticks, quiet)}
    return [one_run(name, sc, capacity) for name, sc in missions.items() for capacity in CAPACITIES]
