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

# 4 ticks/s, as the reliability checks' real-time rows: at 10 ticks/s (15 ms phases) a loaded
# machine made most frames late and a third of the phases overrun
TICKS, QUIET, RATE = 40, 20, 4.0


def realtime(radio: dict[str, object] | None = None, maps: object = "stream") -> Scenario:
    return Scenario.model_validate(
        {
            "seed": 2,
            "ticks": TICKS,
            "sensors": {"count": 8},
            "consensus": {"quiet_ticks": QUIET, "maps": maps},
            "radio": radio or {},
            "emulator": {"timing": "realtime", "tick_rate": RATE},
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


# How far real time must hold here (`EmulatorResult.realtime`; `coopsense run` warns by the
# stricter rule of cli/mission/realtime_held.py). Measured on a 2-core machine with the tests at
# nice 15, one core loaded by a nice-0 spinner and other work loading the machine to 3-10 (60
# missions without latency, 20 with): late frames 4-61% (median 7%), overrun phases at most
# 6.5% (35% with 50 ms of latency), no tick skipped, the wall time at most 1.0005 of nominal.
# CI runs its tests at nice 0, with no other work: the bounds leave that margin and at least
# 1.2x over the worst here. A world at half speed (2x) or a process that cannot keep its
# schedule (overruns, skips, nearly every frame late) fails them.
LATE_AT_MOST = 0.75  # of the frames, without latency injected
OVERRUN_AT_MOST = 0.15  # of the phases (LATENCY_OVERRUN_AT_MOST with latency)
LATENCY_OVERRUN_AT_MOST = 0.5
SKIPPED_AT_MOST = 0.05  # of the ticks
WALL_AT_MOST = 1.05  # the mission's wall time over its nominal: a world behind its clock


def assert_kept_the_clock(
    result: EmulatorResult, late: float = LATE_AT_MOST, overrun: float = OVERRUN_AT_MOST
) -> None:
    """Real time held: the world took its nominal time (never less: it does not run ahead;
    at most WALL_AT_MOST of it), and the shares of late frames (at most `late`), overrun
    phases (at most `overrun`) and skipped ticks stayed within their bounds."""
    sc = result.scenario
    assert result.ticks == TICKS
    nominal = TICKS * sc.emulator.tick_seconds
    assert 0.98 * nominal <= result.wall_seconds <= WALL_AT_MOST * nominal, result.wall_seconds
    held = result.realtime()
    assert held["late_frame_fraction"] <= late, held
    assert held["phase_overrun_fraction"] <= overrun, held
    assert held["skipped_tick_fraction"] <= SKIPPED_AT_MOST, held


def test_without_loss_the_world_keeps_the_clock_and_every_map_ends_on_the_centres() -> None:
    result = emulate(realtime(), "rt-clean")
    assert_kept_the_clock(result)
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
    assert_kept_the_clock(result)
    dropped, delivered = int(result.radio.dropped.sum()), int(result.radio.delivered.sum())
    assert 0.15 < dropped / (dropped + delivered) < 0.4
    ratio = rmse_over_centre(result, STREAM)
    assert np.all(np.abs(ratio - 1.0) <= 1e-2), ratio
    assert result.mass_error() < 1e-9, result.mass_error()
    # the paper's filters, in the same run, stray far further from the centre's map
    paper = rmse_over_centre(result, "design2-weighted")
    assert np.abs(paper - 1.0).max() > 5 * np.abs(ratio - 1.0).max()


def test_frames_later_than_their_round_are_counted_stale_and_credited_by_the_stream() -> None:
    # a phase lasts 0.9 / 6 of a 250 ms tick = 37.5 ms; most deliveries take 50 +- 25 ms. That
    # the per-tick filters leave late frames out cannot be told from a real-time run (nothing
    # to compare it with); tests/agents/test_nodes.py's
    # test_a_late_frame_is_credited_by_the_stream_and_left_out_of_every_per_tick_filter does.
    filters = ["stream", "design2"]  # the stream, and per-tick filters that leave them out
    result = emulate(realtime({"latency_ms": 50, "jitter_ms": 25}, filters), "rt-late")
    # late frames are what it is about
    assert_kept_the_clock(result, late=1.0, overrun=LATENCY_OVERRUN_AT_MOST)
    stale, fresh = counted(result, "stale-frame"), counted(result, "frames-in")
    assert stale > 0.3 * fresh, (stale, fresh)
    assert counted(result, "late-credited") > 0
    for variant, maps in result.maps.items():
        assert np.all(np.isfinite(maps[~np.isnan(maps)])), variant
    ratio = rmse_over_centre(result, STREAM)
    assert np.all(np.abs(ratio - 1.0) <= 1e-2), ratio
    assert result.mass_error() < 1e-9, result.mass_error()
