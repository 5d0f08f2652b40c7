import math

import numpy as np

from coopsense.broker_sim import metrics


def test_map_rmse_counts_unknown_cells_as_zero_and_skips_unobserved_ones() -> None:
    truth = np.array([1.0, 2.0, 3.0])
    est = np.array([[1.0, np.nan, 100.0], [2.0, 2.0, 100.0]])
    observed = np.array([True, True, False])
    assert np.allclose(metrics.map_rmse(est, truth, observed), [math.sqrt(4 / 2), math.sqrt(1 / 2)])


def test_disagreement_is_the_largest_distance_from_the_mean_map() -> None:
    est = np.array([[1.0, 5.0], [3.0, 5.0], [2.0, 8.0]])
    assert metrics.disagreement(est, np.array([True, True])) == 2.0
    assert metrics.disagreement(est, np.array([True, False])) == 1.0


def test_connectivity_of_a_path_and_of_two_pieces() -> None:
    i, j = np.array([0, 1, 2]), np.array([1, 2, 3])
    assert metrics.largest_component_fraction(4, i, j) == 1.0
    # the path P4's Laplacian has lambda_2 = 2 - sqrt(2)
    assert math.isclose(metrics.algebraic_connectivity(4, i, j), 2 - math.sqrt(2))
    assert metrics.largest_component_fraction(5, i[:2], j[:2]) == 3 / 5
    assert abs(metrics.algebraic_connectivity(5, i[:2], j[:2])) < 1e-12


def test_lattice_energy_min_distance_and_tracking_by_hand() -> None:
    q = np.array([[0.0, 0.0], [1.5, 0.0], [0.0, 0.5]])
    i, j = np.array([0, 0]), np.array([1, 2])
    # (1.5 - 1)^2 + (0.5 - 1)^2 over 2 edges + 1
    assert math.isclose(metrics.lattice_deviation_energy(q, i, j, 1.0), 0.5 / 3)
    assert math.isclose(metrics.min_distance(q, 1.2), 0.5)
    assert math.isclose(metrics.tracking_error(q, np.array([0.5, 0.0])), math.hypot(0, 0.5 / 3))
    assert metrics.coverage(np.array([True, False, True, True])) == 0.75
