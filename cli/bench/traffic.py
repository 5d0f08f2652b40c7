"""Benchmark of the traffic: what a swarm publishes per tick, and what a round frame weighs.

Counted on the sans-IO twin of the emulator (`broker_sim.lockstep`, the sensors in two hosts
as `coopsense run` splits them), which sends exactly the emulator's messages in the same wire
format; counting them on the wire would load the machine being measured.

- The paper mission, whole, with the default maps: payload bytes per tick by key kind (ticks,
  controls, frames, deliveries, states, readings) and in all.
- A large grid: 100 sensors over [-25, 25]^2 at the paper's cell spacing (a 100 x 100 grid),
  for `ticks` ticks of which the last `quiet` have sensing off (so the comparison below
  measures where the consensus settles, not how far it lags behind fresh readings): the mean
  size of a round frame, and the streaming map against the centralized one in the reference at
  the end (RMSE ratio, mean and worst sensor), which the twin equals bit for bit.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np

from coopsense.agents.coverage import mission_ticks
from coopsense.agents.fusion import STREAM
from coopsense.broker_sim import metrics
from coopsense.broker_sim.lockstep import run_lockstep_inprocess
from coopsense.broker_sim.reference import run_reference
from coopsense.protocol.frames import Batch, RoundFrame
from coopsense.protocol.scenario import Scenario
from coopsense.protocol.wire import peek

HOSTS = 2


def per_tick(scenario: Scenario, ticks: int) -> tuple[dict[str, float], list[int]]:
    """(bytes per tick by key kind and in all, the size of every round frame)."""
    size: Counter[str] = Counter()
    frames: list[int] = []

    def tally(kind: str, data: bytes) -> None:
        size[kind] += len(data)
        if kind == "radio/tx":
            for _, raw in Batch.from_bytes(data).messages():
                head = peek(raw)
                if head is not None and head.kind == RoundFrame.LAYOUT.kind:
                    frames.append(len(raw))

    run_lockstep_inprocess(scenario, ticks, tally, hosts=HOSTS)
    row = {f"{kind} bytes": size[kind] / ticks for kind in sorted(size)}
    row["all bytes"] = sum(size.values()) / ticks
    return row, frames


def large_grid(ticks: int, quiet: int) -> Scenario:
    """100 sensors on a 100 x 100 grid at the paper's spacing (0.5): [-25, 25]^2."""
    return Scenario.model_validate(
        {
            "ticks": ticks,
            "consensus": {"quiet_ticks": quiet},
            "sensors": {"count": 100, "start_corner": [-25.0, -25.0]},
            "grid": {
                "x_min": -25,
                "x_max": 25,
                "y_min": -25,
                "y_max": 25,
                "cells_x": 100,
                "cells_y": 100,
            },
        }
    )


def bench_traffic(large_ticks: int = 300, quiet: int = 40) -> dict[str, Any]:
    paper = Scenario()
    whole, paper_frames = per_tick(paper, mission_ticks(paper))
    large = large_grid(large_ticks, quiet)
    _, large_frames = per_tick(large, large_ticks)
    ref = run_reference(large, metrics_every=0)
    truth, observed = ref.truth, ref.observed
    ratio = metrics.map_rmse(ref.maps[STREAM], truth, observed) / metrics.map_rmse(
        ref.centralized, truth, observed
    )
    return {
        "paper_mission_per_tick": whole,
        "paper_mission_round_frame_mean_bytes": float(np.mean(paper_frames)),
        "large_grid": {
            "sensors": large.sensors.count,
            "cells": large.grid.n_cells,
            "ticks": large_ticks,
            "quiet_ticks": quiet,
            "round_frame_mean_bytes": float(np.mean(large_frames)),
            "stream_rmse_over_centralized_mean": float(np.mean(ratio)),
            "stream_rmse_over_centralized_worst": float(np.max(ratio)),
        },
        "targets": {
            "paper_bytes_per_tick": 300_000,
            "large_round_frame_bytes": 5_000,
            "large_rmse_ratio": 1.001,
        },
    }
