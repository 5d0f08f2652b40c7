import numpy as np

from coopsense.broker_sim.sensing import Sensing, measurement_variance
from coopsense.protocol.scenario import Scenario


def test_variance_is_eq_5() -> None:
    # V = (d^2 + c_v) / r_s^2 with d = 1, c_v = 0.01, r_s = 2
    assert measurement_variance(np.array([1.0]), 2.0, 0.01)[0] == (1.0 + 0.01) / 4.0


def test_a_sensor_observes_exactly_the_cells_within_its_sensing_range() -> None:
    sensing = Sensing(Scenario())
    q = np.array([[0.1, 0.2], [-5.9, 5.8], [7.0, 7.0], [20.0, 0.0]])
    sensor, cell, dist_sq = sensing.observed(q)
    for i in range(len(q)):
        d = np.linalg.norm(sensing.centres - q[i], axis=1)
        assert set(cell[sensor == i].tolist()) == set(np.flatnonzero(d <= 2.0).tolist())
    assert np.allclose(dist_sq, np.sum((sensing.centres[cell] - q[sensor]) ** 2, axis=1))
    assert not np.any(sensor == 3)  # far outside: nothing observed, not a zero reading


def test_observations_come_sorted_by_sensor_then_cell() -> None:
    sc = Scenario.model_validate({"grid": {"cells_x": 31, "cells_y": 17}})  # not square
    sensing = Sensing(sc)
    q = np.random.default_rng(3).uniform(-7.0, 7.0, size=(40, 2))  # some at the edges
    sensor, cell, _ = sensing.observed(q)
    assert len(cell) > 40
    key = sensor * sc.grid.n_cells + cell
    assert np.all(np.diff(key) > 0)


def test_noise_depends_on_seed_tick_and_sensor_only() -> None:
    sensing = Sensing(Scenario())
    q = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, -1.0]])
    swarm = sensing.read(q, tick=17)
    alone = sensing.read(q[[2]], tick=17, ids=np.array([2]))
    mine = swarm.of(2)
    assert np.array_equal(alone.cell, mine.cell)
    assert np.array_equal(alone.value, mine.value)
    assert not np.array_equal(sensing.read(q, tick=18).value, swarm.value)


def test_noise_is_zero_mean_with_variance_v() -> None:
    sensing = Sensing(Scenario())
    q = np.random.default_rng(1).uniform(-5, 5, size=(400, 2))
    r = sensing.read(q, tick=3)
    z = (r.value - sensing.truth[r.cell]) / np.sqrt(r.variance)
    assert len(z) > 10_000
    assert abs(z.mean()) < 0.05
    assert abs(z.var() - 1.0) < 0.05
