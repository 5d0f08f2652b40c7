"""The real-time mode over real Zenoh sessions on loopback: the world on the wall clock, no one
waiting for anyone, and the streaming filter keeping every map on the fusion centre's."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from numpy.typing import NDArray

from coopsense.agents.fusion import STREAM
from coopsense.broker_sim import metrics
from coopsense.broker_sim.field import cell_centres, field_values
from coopsense.cli.mission.orchestrate import EmulatorResult, run_emulated
from coopsense.protocol.scenario import Scenario

pytestmark = pytest.mark.slow

TICKS, QUIET = 80, 20


def realtime(radio: dict[str, object] | None = None, maps: object = "stream") -> Scenario:
    return Scenario.model_validate(
        {
            "seed": 2,
            "ticks": TICKS,
            "sensors": {"count": 8},
            "consensus": {"quiet_ticks": QUIET, "maps": maps},
            "radio": radio or {},
            "emulator": {"timing": "realtime", "tick_rate": 10},
        }
    )


def emulate(sc: Scenario, swarm: str) -> EmulatorResult:
    return asyncio.run(asyncio.wait_for(run_emulated(sc, procs=2, swarm=swarm), 120))


def rmse_over_centre(result: EmulatorResult, variant: str) -> NDArray[np.float64]:
    """Each sensor's map RMSE over the fusion centre's (unknown cells count as 0)."""
    sc = result.scenario
    truth = field_values(sc.field, cell_centres(sc.grid))
    seen = result.centralized_confidence > 0
    mine = metrics.map_rmse(result.maps[variant], truth, seen)
    return mine / metrics.map_rmse(result.centralized, truth, seen)


def counted(result: EmulatorResult, key: str) -> int:
    return sum(c.get(key, 0) for c in result.sensor_counts)


def test_without_loss_the_world_keeps_the_clock_and_every_map_ends_on_the_centres() -> None:
    sc = realtime()
    result = emulate(sc, "rt-clean")
    assert result.ticks == TICKS
    # on the clock: never faster than tick_rate (it may be a little slower when loaded)
    assert result.wall_seconds >= 0.98 * TICKS * sc.emulator.tick_seconds
    assert int(result.radio.delivered.sum()) > 0
    ratio = rmse_over_centre(result, STREAM)
    assert np.all(np.abs(ratio - 1.0) <= 1e-3), ratio
    assert result.mass_error() < 1e-9, result.mass_error()


@pytest.mark.parametrize(
    "loss",
    [
        {"model": "bernoulli", "p": 0.3},
        {"model": "gilbert_elliott", "p_good_to_bad": 0.1, "p_bad_to_good": 0.3},
    ],
    ids=["bernoulli-30", "gilbert-elliott-25"],
)
def test_under_loss_every_map_stays_within_1_percent_and_the_paper_filters_drift(
    loss: dict[str, object],
) -> None:
    result = emulate(realtime({"loss": loss}, ["stream", "design2"]), f"rt-{loss['model']}")
    dropped, delivered = int(result.radio.dropped.sum()), int(result.radio.delivered.sum())
    assert 0.15 < dropped / (dropped + delivered) < 0.4
    ratio = rmse_over_centre(result, STREAM)
    assert np.all(np.abs(ratio - 1.0) <= 1e-2), ratio
    assert result.mass_error() < 1e-9, result.mass_error()
    # the paper's filters, in the same run, stray far further from the centre's map
    paper = rmse_over_centre(result, "design2-weighted")
    assert np.abs(paper - 1.0).max() > 5 * np.abs(ratio - 1.0).max()


def test_frames_later_than_their_round_are_counted_stale_and_credited_by_the_stream() -> None:
    # a phase lasts 0.9 / 6 of a 100 ms tick = 15 ms; most deliveries take 20 +- 10 ms. That
    # the per-tick filters leave late frames out cannot be told from a real-time run (nothing
    # to compare it with); tests/agents/test_node.py's
    # test_a_late_frame_is_credited_by_the_stream_and_left_out_of_every_per_tick_filter does.
    result = emulate(realtime({"latency_ms": 20, "jitter_ms": 10}, "all"), "rt-late")
    stale, fresh = counted(result, "stale-frame"), counted(result, "frames-in")
    assert stale > 0.3 * fresh, (stale, fresh)
    assert counted(result, "late-credited") > 0
    for variant, maps in result.maps.items():
        assert np.all(np.isfinite(maps[~np.isnan(maps)])), variant
    ratio = rmse_over_centre(result, STREAM)
    assert np.all(np.abs(ratio - 1.0) <= 1e-2), ratio
    assert result.mass_error() < 1e-9, result.mass_error()
