import math

import numpy as np

from coopsense.broker_sim.field import cell_centres, field_values, gaussian_density
from coopsense.protocol.scenario import FieldSpec, GaussianComponent, GridSpec


def test_grid_has_625_cells_centred_from_minus_6_to_6() -> None:
    centres = cell_centres(GridSpec())
    assert centres.shape == (625, 2)
    assert np.allclose(np.unique(centres[:, 0]), np.arange(-6.0, 6.01, 0.5))
    # cell k = iy * 25 + ix: x varies fastest
    assert tuple(centres[1]) == (-5.5, -6.0)
    assert tuple(centres[25]) == (-6.0, -5.5)


def test_density_at_the_mean_of_a_unit_gaussian_is_one_over_two_pi() -> None:
    val = gaussian_density(np.array([[0.0, 0.0]]), np.zeros(2), np.eye(2))
    assert math.isclose(val[0], 1.0 / (2.0 * math.pi))


def test_density_matches_a_hand_computation() -> None:
    # C = [[2, 0.5], [0.5, 1]]: det = 1.75, C^-1 = [[1, -0.5], [-0.5, 2]] / 1.75
    # z - mu = (1, -1): quad = (1 + 0.5 + 0.5 + 2) / 1.75 = 4 / 1.75
    cov = np.array([[2.0, 0.5], [0.5, 1.0]])
    val = gaussian_density(np.array([[2.0, 0.0]]), np.array([1.0, 1.0]), cov)
    expected = math.exp(-0.5 * 4.0 / 1.75) / (2.0 * math.pi * math.sqrt(1.75))
    assert math.isclose(val[0], expected, rel_tol=1e-12)


def test_field_is_the_weighted_sum_of_its_components() -> None:
    comp_a = GaussianComponent(weight=3.0, mean=(0.0, 0.0), cov=((1.0, 0.0), (0.0, 1.0)))
    comp_b = GaussianComponent(weight=-2.0, mean=(1.0, 0.0), cov=((1.0, 0.0), (0.0, 1.0)))
    z = np.array([[1.0, 0.0]])
    expected = 3.0 * math.exp(-0.5) / (2 * math.pi) - 2.0 / (2 * math.pi)
    assert math.isclose(field_values(FieldSpec(components=[comp_a, comp_b]), z)[0], expected)


def test_paper_field_peaks_at_the_most_concentrated_component() -> None:
    # theta_4 / (2 pi sqrt(det C_4)) = 20 / (2 pi * 1.239) = 2.57 beats
    # theta_1 / (2 pi sqrt(det C_1)) = 30 / (2 pi * 2.230) = 2.14
    grid = GridSpec()
    values = field_values(FieldSpec(), cell_centres(grid))
    peak = cell_centres(grid)[np.argmax(values)]
    assert tuple(peak) == (4.0, -4.0)
    det4 = 1.25**2 - 0.1666**2
    assert math.isclose(values.max(), 20 / (2 * math.pi * math.sqrt(det4)), rel_tol=1e-3)
