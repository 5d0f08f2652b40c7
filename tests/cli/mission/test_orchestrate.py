"""The emulator over real Zenoh sessions on loopback, against the reference simulation."""

import asyncio
from pathlib import Path

import numpy as np
import pytest

from coopsense.agents.fusion import MAPS, STREAM
from coopsense.broker_sim.reference import run_reference
from coopsense.cli.mission.orchestrate import EmulatorResult, run_emulated, split_ids
from coopsense.cli.reports.run_report import report_of
from coopsense.protocol.messages import Fault
from coopsense.protocol.scenario import Scenario


def small(
    loss: dict[str, object] | None = None,
    tolerance: float | None = None,
    capacity: float | None = None,
    frame_bytes: int | None = None,
) -> Scenario:
    """40 ticks of mission and 20 quiet ones, every map running; `tolerance` 0 makes the
    streaming filter plain running-sums consensus, which the quiet ticks settle to 1e-9;
    `capacity` bounds the channel (bytes per second), `frame_bytes` the stream's frames."""
    consensus: dict[str, object] = {"quiet_ticks": 20, "maps": "all", "frame_bytes": frame_bytes}
    if tolerance is not None:
        consensus["push_tolerance"] = tolerance
    return Scenario.model_validate(
        {
            "seed": 2,
            "ticks": 60,
            "sensors": {"count": 8},
            "consensus": consensus,
            "radio": {"loss": loss or {}, "channel": {"capacity": capacity}},
            "emulator": {"round_timeout": 20, "control_timeout": 20},
        }
    )


def emulate(sc: Scenario, procs: int) -> EmulatorResult:
    return asyncio.run(asyncio.wait_for(run_emulated(sc, procs=procs, swarm=f"t{procs}"), 120))


def assert_equals_reference(result: EmulatorResult, sc: Scenario) -> None:
    ref = run_reference(sc, with_loss=True, metrics_every=0)
    assert result.ticks == ref.ticks
    # bit for bit, as the README says: the same numbers computed in the same order
    assert np.array_equal(result.trajectory, ref.trajectory)
    for v in MAPS:
        assert np.array_equal(result.maps[v], ref.maps[v], equal_nan=True), v
    assert np.array_equal(result.centralized, ref.centralized, equal_nan=True)


@pytest.mark.slow
@pytest.mark.parametrize("seconds", [0.001, 0.3])
def test_a_pause_stalls_no_round_and_no_tick(seconds: float) -> None:
    # a sensor paused at the start of a tick drops it: the radio and the world must not wait
    # for its frames or control of that tick (they would until their 3 s timeouts)
    sc = Scenario.model_validate(
        {
            "ticks": 40,
            "sensors": {"count": 6},
            "emulator": {"round_timeout": 3, "control_timeout": 3},
        }
    )
    pause = Fault(kind="pause", sensors=[4], seconds=seconds, at_tick=20)
    run = run_emulated(sc, procs=2, swarm="tpause", faults=[pause])
    result = asyncio.run(asyncio.wait_for(run, 120))
    assert result.sensor_counts[4]["resyncs"] == 1  # the pause happened
    assert result.ticks == 40
    assert result.alive_at_end == list(range(6))
    assert result.radio.rejected.get("late-round", 0) == 0
    assert result.late.sum() == 0  # no control came after the world's timeout
    # the fault's history, as metrics.json carries it
    history = report_of(result, Path("out"))["faults"]
    assert (history[0]["kind"], history[0]["tick"], history[0]["sensors"]) == ("pause", 20, [4])
    assert all(f["wall"] > 0 for f in history)
    assert history[0]["seconds"] == seconds


def test_split_ids_covers_every_sensor_once() -> None:
    assert split_ids(8, 3) == [[0, 1, 2], [3, 4, 5], [6, 7]]
    assert split_ids(2, 5) == [[0], [1]]


@pytest.mark.slow
def test_lockstep_equals_the_reference_in_one_process_and_in_three() -> None:
    sc = small(tolerance=0.0)
    one, three = emulate(sc, 1), emulate(sc, 3)
    assert one.procs == 1
    assert three.procs == 3
    assert_equals_reference(one, sc)
    assert_equals_reference(three, sc)
    for v in MAPS:
        assert np.array_equal(one.maps[v], three.maps[v], equal_nan=True)
    assert int(one.radio.delivered.sum()) > 0
    # settled, every sensor's streaming map is the fusion centre's
    scale = np.nanmax(np.abs(one.centralized))
    for row in one.maps[STREAM]:
        assert np.array_equal(np.isnan(row), np.isnan(one.centralized))
        assert np.nanmax(np.abs(row - one.centralized)) <= 1e-9 * scale


@pytest.mark.slow
def test_lockstep_equals_the_reference_under_a_loss_pattern() -> None:
    sc = small({"model": "bernoulli", "p": 0.3})
    result = emulate(sc, 2)
    dropped, delivered = int(result.radio.dropped.sum()), int(result.radio.delivered.sum())
    assert 0.2 < dropped / (dropped + delivered) < 0.4
    assert_equals_reference(result, sc)


@pytest.mark.slow
def test_lockstep_equals_the_reference_through_a_bounded_channel_a_budget_and_loss() -> None:
    sc = small({"model": "bernoulli", "p": 0.2}, capacity=150_000.0, frame_bytes=900)
    result = emulate(sc, 2)
    ref = run_reference(sc, with_loss=True, metrics_every=0)
    assert int(result.radio.channel.sum()) == ref.frames_lost_to_channel > 0
    assert sum(b.get("cut", 0.0) for b in result.sensor_books) == ref.frames_cut > 0
    assert int(result.radio.dropped.sum()) == ref.frames_lost > 0
    assert_equals_reference(result, sc)


@pytest.mark.slow
def test_lockstep_with_kills_and_restarts_at_ticks_equals_the_reference() -> None:
    """The survivors undo the killed at the kill's tick, which every part knows; the world
    takes a restarted sensor back at the restart's: bit for bit, as the reference does it."""
    sc = small({"model": "bernoulli", "p": 0.2})
    faults = [
        Fault(kind="kill", sensors=[1], at_tick=12),
        Fault(kind="kill", sensors=[6], at_tick=17),
        Fault(kind="restart", sensors=[1], at_tick=29),
    ]
    run = run_emulated(sc, procs=2, swarm="tkills", faults=faults)
    result = asyncio.run(asyncio.wait_for(run, 120))
    logged = [(f["kind"], f["tick"]) for f in result.faults if f["kind"] in ("kill", "restart")]
    assert logged == [("kill", 12), ("kill", 17), ("restart", 29)]  # it happened, at its tick
    assert not result.alive[20, 1]
    assert result.alive[30, 1]
    assert not result.alive[-1, 6]
    assert result.counted("undone") >= 2 * 6
    ref = run_reference(sc, with_loss=True, metrics_every=0, faults=faults)
    assert np.array_equal(result.trajectory, ref.trajectory)
    for v in MAPS:
        assert np.array_equal(result.maps[v], ref.maps[v], equal_nan=True), v
    assert np.array_equal(result.centralized, ref.centralized, equal_nan=True)


@pytest.mark.slow
def test_a_sensor_takes_in_only_frames_the_radio_delivered_to_it() -> None:
    result = emulate(small(), 2)
    for i, counts in enumerate(result.sensor_counts):
        assert counts["frames-in"] == int(result.radio.delivered[i]) > 0
        assert not any(k.startswith("rejected") for k in counts)
