import numpy as np

from coopsense.agents.fusion import TemporalFusion
from coopsense.broker_sim.centralized import CentralizedFusion


def test_weighted_update_is_eq_30_step_by_step() -> None:
    fusion = TemporalFusion(1)
    e_bar, w_bar = None, 0.0
    for e, w in [(4.0, 0.5), (2.0, 1.5), (7.0, 0.25)]:
        fusion.update(np.array([0]), np.array([e]), np.array([w]))
        # eq 29 for the first, eq 30 after
        e_bar = e if e_bar is None else (w_bar * e_bar + w * e) / (w_bar + w)
        w_bar += w  # eq 28
        assert np.isclose(fusion.weighted()[0], e_bar)
        assert np.isclose(fusion.confidence()[0], w_bar)


def test_normal_average_is_the_plain_mean_and_unseen_cells_have_no_value() -> None:
    fusion = TemporalFusion(3)
    fusion.update(np.array([0, 2]), np.array([1.0, 5.0]), np.array([9.0, 1.0]))
    fusion.update(np.array([0]), np.array([3.0]), np.array([1.0]))
    out = fusion.normal()
    assert out[0] == 2.0
    assert out[2] == 5.0
    assert np.isnan(out[1])
    assert np.isnan(fusion.weighted()[1])


def test_centralized_is_the_inverse_variance_mean_of_all_measurements() -> None:
    centre = CentralizedFusion(2)
    centre.add(np.array([0, 0, 1]), np.array([1.0, 4.0, 2.0]), np.array([0.5, 2.0, 1.0]))
    centre.add(np.array([0]), np.array([3.0]), np.array([1.0]))
    expected = (1 / 0.5 + 4 / 2 + 3 / 1) / (1 / 0.5 + 1 / 2 + 1 / 1)
    assert np.isclose(centre.estimate()[0], expected)
    assert centre.estimate()[1] == 2.0
    assert centre.count == 4
