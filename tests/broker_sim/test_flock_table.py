"""The flock for any n (broker_sim/flock_table.py, the rules in agents/flocking.py,
agents/coverage.py and broker_sim/dynamics.py): the scaled scenarios, and the table's targets on
shortened missions."""

from __future__ import annotations

import math

import pytest

from coopsense.agents.coverage import CoveragePath
from coopsense.agents.flocking import FlockingParams, tracking_scale
from coopsense.broker_sim.dynamics import initial_state
from coopsense.broker_sim.flock_table import run_row, scaled_scenario, short_ticks
from coopsense.protocol.scenario import Scenario


@pytest.mark.parametrize("n", [10, 40, 100, 200])
def test_area_side_scales_as_sqrt_n_over_20_around_the_paper_centre(n: int) -> None:
    paper, sc = Scenario().grid, scaled_scenario(n).grid
    scale = math.sqrt(n / 20)
    assert math.isclose(sc.x_max - sc.x_min, scale * (paper.x_max - paper.x_min))
    assert math.isclose(sc.y_max - sc.y_min, scale * (paper.y_max - paper.y_min))
    assert math.isclose(sc.x_min + sc.x_max, 0.0, abs_tol=1e-12)
    assert sc.spacing == pytest.approx(paper.spacing, rel=0.05)  # the paper's cell size
    assert scaled_scenario(n).coverage.line_spacing == Scenario().coverage.line_spacing


def test_n_20_is_the_paper_scenario_and_keeps_its_gains_speed_and_start() -> None:
    paper = Scenario()
    assert scaled_scenario(20) == paper
    params = FlockingParams.from_scenario(paper)
    assert (params.c1_alpha, params.c2_alpha) == (30.0, 2 * math.sqrt(30.0))
    assert (params.c1_t, params.c2_t, params.c1_mc, params.c2_mc) == paper.flocking.gains[2:]
    assert CoveragePath(paper).speed == paper.coverage.speed
    assert tracking_scale(20) == 1.0 == tracking_scale(10)


def test_rules_for_large_and_3d_flocks() -> None:
    big = scaled_scenario(100)
    params = FlockingParams.from_scenario(big)
    assert math.isclose(params.c1_t, 0.5 * 20 / 100)
    assert math.isclose(params.c2_t, 2 * math.sqrt(params.c1_t))
    assert math.isclose(CoveragePath(big).speed, math.sqrt(20 / 100))
    q, _ = initial_state(big)
    assert abs(q[1, 0] - q[0, 0]) > big.lattice_distance - 2 * big.sensors.start_jitter
    assert FlockingParams.from_scenario(scaled_scenario(20, 3)).c2_alpha < 2 * math.sqrt(30.0)


@pytest.mark.slow
@pytest.mark.parametrize(("n", "dims"), [(10, 2), (20, 2), (40, 2), (100, 2), (40, 3)])
def test_shortened_mission_holds_the_flock(n: int, dims: int) -> None:
    sc = scaled_scenario(n, dims)
    row = run_row(sc, short_ticks(sc))
    assert row.min_distance_over_d >= 0.3, row  # no collision: 0.3 d at the closest
    assert row.min_largest_component == 1.0, row  # one component from tick 10 on
    assert dims == 3 or row.coverage == 1.0, row  # every cell swept so far observed
    assert row.max_tracking_error <= 0.5, row  # after tick 100 (the paper's mission: 0.33)
    assert row.failures == []
