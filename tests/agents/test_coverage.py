import numpy as np

from coopsense.agents.coverage import CoveragePath, mission_ticks
from coopsense.protocol.scenario import Scenario


def test_path_mows_the_paper_area_with_lines_three_apart() -> None:
    path = CoveragePath(Scenario())
    ys = np.unique(path.waypoints[:, 1])
    assert np.allclose(ys, [-4.5, -1.5, 1.5, 4.5])
    assert np.allclose(np.diff(ys), 3.0)
    assert path.length == 4 * 9 + 3 * 3


def test_leader_moves_at_constant_speed_along_the_path_and_then_holds() -> None:
    sc = Scenario()
    path = CoveragePath(sc)
    qs = np.array([path.leader(t)[0] for t in range(path.travel_ticks)])
    step = np.linalg.norm(np.diff(qs, axis=0), axis=1)
    corners = step < sc.coverage.speed * sc.dt - 1e-9  # a step that cuts a corner is shorter
    assert np.allclose(step[~corners], sc.coverage.speed * sc.dt)
    assert corners.sum() <= len(path.waypoints)
    q_end, p_end = path.leader(path.travel_ticks + 5)
    assert np.allclose(q_end, path.waypoints[-1])
    assert np.allclose(p_end, 0.0)
    _, p0 = path.leader(0)
    assert np.isclose(np.linalg.norm(p0), sc.coverage.speed)


def test_mission_ticks_default_to_the_path_and_obey_an_explicit_value() -> None:
    sc = Scenario()
    assert mission_ticks(sc) == CoveragePath(sc).travel_ticks + sc.coverage.settle_ticks
    assert mission_ticks(Scenario(ticks=12)) == 12


def test_leader_is_3d_when_the_flock_is() -> None:
    q, p = CoveragePath(Scenario.model_validate({"sensors": {"dims": 3}})).leader(3)
    assert q.shape == (3,)
    assert q[2] == 0.0
    assert p[2] == 0.0


def test_the_trail_is_the_waypoints_passed_then_the_leader() -> None:
    path = CoveragePath(Scenario())
    assert np.array_equal(path.trail(0), path.waypoints[:1])  # at the first waypoint
    tick = path.travel_ticks // 2
    trail = path.trail(tick)
    assert np.array_equal(trail[-1], path.leader(tick)[0][:2])
    assert np.array_equal(trail[:-1], path.waypoints[: len(trail) - 1])
    walked = np.hypot(*np.diff(trail, axis=0).T).sum()
    assert np.isclose(walked, tick * Scenario().dt * path.speed)
