"""A run's report: the animation's frames, from maps taken over Zenoh as the mission goes, and
the flock's figures of a mission with a sensor killed."""

import asyncio
from pathlib import Path

import numpy as np
import pytest
from PIL import Image, ImageSequence

from coopsense.agents.fusion import STREAM
from coopsense.broker_sim.reference import ReferenceSimulation
from coopsense.cli.mission.animated import SHOWN_SENSOR, animation_ticks
from coopsense.cli.mission.orchestrate import run_emulated
from coopsense.cli.reports.run_report import flock_frames, report_of, write_animation
from coopsense.protocol.messages import Fault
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


def survivors_figures(
    q: np.ndarray, q_t: np.ndarray, r: float, d: float
) -> tuple[float, float, float, float, float]:
    """The flock's shape of positions `q` computed here from scratch, by brute force: its
    largest component's share (breadth first), its algebraic connectivity, its smallest
    distance, its tracking error and its lattice energy."""
    n = len(q)
    dist = np.linalg.norm(q[:, None, :] - q[None, :, :], axis=-1)
    near = (dist <= r) & ~np.eye(n, dtype=bool)
    seen, largest = set(), 0
    for start in range(n):
        if start in seen:
            continue
        group, todo = {start}, [start]
        while todo:
            for j in np.flatnonzero(near[todo.pop()]).tolist():
                if j not in group:
                    group.add(j)
                    todo.append(j)
        seen |= group
        largest = max(largest, len(group))
    laplacian = np.diag(near.sum(axis=1)) - near.astype(float)
    pairs = dist[np.triu(near)]
    return (
        largest / n,
        float(np.sort(np.linalg.eigvalsh(laplacian))[1]),
        float(dist[~np.eye(n, dtype=bool)].min()),
        float(np.linalg.norm(q.mean(axis=0) - q_t)),
        float(np.sum((pairs - d) ** 2) / (len(pairs) + 1)),
    )


@pytest.mark.slow
def test_a_sensor_killed_at_tick_10_of_300_stays_put_and_the_figures_are_the_survivors() -> None:
    n, dead, at = 6, 4, 10
    sc = Scenario.model_validate({"seed": 5, "ticks": 300, "sensors": {"count": n}})
    kill = Fault(kind="kill", sensors=[dead], at_tick=at)
    run = run_emulated(sc, procs=1, swarm="tkill", faults=[kill])  # one batch: the cheapest
    result = asyncio.run(asyncio.wait_for(run, 120))
    assert result.ticks == 300
    survivors = [i for i in range(n) if i != dead]
    assert result.alive_at_end == survivors  # the kill happened
    # its body stopped where it was at tick 10 and stayed there, to the bit
    stopped = result.trajectory[at, dead]
    assert not np.array_equal(result.trajectory[at - 1, dead], stopped)  # it was moving
    assert all(np.array_equal(q, stopped) for q in result.trajectory[at:, dead])
    living = np.ones((300, n), dtype=bool)
    living[at:, dead] = False
    assert np.array_equal(result.alive, living)
    # the flock went on without it: by the end it is far from every survivor
    end = result.trajectory[-1]
    assert np.linalg.norm(end[survivors] - stopped, axis=1).min() > 3 * sc.sensors.comm_range

    # the report's figures are those of the survivors alone, as if it had never been there
    r, d = sc.sensors.comm_range, sc.lattice_distance
    by_tick = [
        survivors_figures(result.trajectory[t][living[t]], result.leader[t], r, d)
        for t in range(300)
    ]
    swarm = report_of(result, Path("out"))["swarm"]
    expected = {
        "min_largest_component_fraction": min(f[0] for f in by_tick),
        "min_algebraic_connectivity": min(f[1] for f in by_tick),
        "min_inter_sensor_distance": min(f[2] for f in by_tick),
        "max_tracking_error_after_100_ticks": max(f[3] for f in by_tick[100:]),
        "final_lattice_energy": by_tick[-1][4],
    }
    for name, value in expected.items():
        assert swarm[name] == pytest.approx(value, rel=1e-9, abs=1e-12), name
    assert swarm["min_largest_component_fraction"] == 1.0  # the survivors kept together
    assert (swarm["most_sensors_out"], swarm["sensors_out_at_end"]) == (1, 1)
    # counting the dead body where it stopped would have split the flock
    with_it = survivors_figures(end, result.leader[-1], r, d)
    assert with_it[0] < 1.0
