"""A run's report: the animation's frames, from maps taken over Zenoh as the mission goes."""

import asyncio
from pathlib import Path

import numpy as np
import pytest
from PIL import Image, ImageSequence

from coopsense.agents.fusion import STREAM
from coopsense.broker_sim.reference import ReferenceSimulation
from coopsense.cli.mission.animated import SHOWN_SENSOR, animation_ticks
from coopsense.cli.mission.orchestrate import run_emulated
from coopsense.cli.reports.run_report import flock_frames, write_animation
from coopsense.protocol.scenario import Scenario
from tests.cli.mission.test_orchestrate import assert_equals_reference


@pytest.mark.slow
def test_the_animations_snapshots_change_nothing_and_show_what_the_reference_knew(
    tmp_path: Path,
) -> None:
    every_map = {"maps": "all"}  # as assert_equals_reference compares them all
    sc = Scenario.model_validate(
        {"seed": 3, "ticks": 60, "sensors": {"count": 6}, "consensus": every_map}
    )
    wanted = animation_ticks(sc)
    assert len(wanted) == 39  # 40 pictures over 60 ticks, the last the final map
    run = run_emulated(sc, procs=2, swarm="tanim", snapshot_ticks=wanted)
    result = asyncio.run(asyncio.wait_for(run, 120))
    assert len(result.snapshots) == len(wanted)  # every snapshot was taken
    assert_equals_reference(result, sc)  # in lockstep, taking them changed nothing

    # the reference's own map of the shown sensor and its positions after every tick
    sim = ReferenceSimulation(sc)
    maps: dict[int, np.ndarray] = {0: sim.maps()[STREAM][SHOWN_SENSOR].copy()}
    positions: dict[int, np.ndarray] = {0: sim.q[:, :2].copy()}

    def keep(done: int, _of: int) -> None:
        maps[done] = sim.maps()[STREAM][SHOWN_SENSOR].copy()
        positions[done] = sim.q[:, :2].copy()

    sim.run(metrics_every=0, progress=keep)
    frames = flock_frames(result)
    assert len(frames) >= len(wanted) // 2  # a snapshot late by a tick may share its frame
    assert frames[-1].tick == 60
    assert [f.tick for f in frames] == sorted({f.tick for f in frames})
    for f in frames:
        assert np.allclose(f.sensors, positions[f.tick], rtol=0, atol=1e-9), f.tick
    # the final picture is the final map; a snapshot's is its sensor's map after `tick`
    # ticks, part of the way into the next: it knows what the reference knew after `tick`
    # ticks and no more than after the next
    assert np.array_equal(frames[-1].values, maps[60], equal_nan=True)
    for f in frames[:-1]:
        knows = np.isfinite(f.values)
        assert np.all(knows[np.isfinite(maps[f.tick])]), f.tick
        assert not np.any(knows[np.isnan(maps[f.tick + 1])]), f.tick
    known = [int(np.isfinite(f.values).sum()) for f in frames]
    assert known[0] < known[-1]  # the map fills in

    (path,) = write_animation(result, tmp_path)
    assert path == tmp_path / "flock.gif"
    with Image.open(path) as gif:
        assert sum(1 for _ in ImageSequence.Iterator(gif)) == len(frames)
