"""The reference simulation on the paper scenario: the properties the issue asks of it."""

import numpy as np
import pytest

from coopsense.agents.fusion import STREAM, VARIANTS
from coopsense.broker_sim.reference import ReferenceResult, run_reference
from coopsense.protocol.scenario import FILTERS, Scenario


@pytest.fixture(scope="module")
def paper_run() -> ReferenceResult:
    return run_reference(Scenario(), filters=FILTERS)


def final_rmse(result: ReferenceResult, variant: str) -> np.ndarray:
    return result.metrics.rmse[variant][-1]


@pytest.mark.slow
def test_every_cell_of_the_paper_area_is_observed(paper_run: ReferenceResult) -> None:
    assert paper_run.metrics.coverage[-1] == 1.0
    assert paper_run.observed.all()


@pytest.mark.slow
def test_the_flock_stays_connected_never_collides_and_tracks_the_leader(
    paper_run: ReferenceResult,
) -> None:
    m = paper_run.metrics
    assert len(m.tick) == paper_run.ticks
    assert min(m.largest_component) == 1.0
    assert min(m.algebraic_connectivity) > 0.0
    assert min(m.min_distance) > paper_run.scenario.collision_distance
    assert max(m.tracking_error[100:]) < 0.5


@pytest.mark.slow
def test_weighted_update_beats_normal_average_for_design_2(paper_run: ReferenceResult) -> None:
    assert (
        final_rmse(paper_run, "design2-weighted").mean()
        < final_rmse(paper_run, "design2-normal").mean()
    )


@pytest.mark.slow
def test_design_1s_weighted_update_gains_nothing_over_the_normal_average(
    paper_run: ReferenceResult,
) -> None:
    """The paper's defect (DESIGN.md §3.1), measured rather than hidden.

    Design 1's CF2 input is w_ii = 1 - sum_j c1 / (V_i + V_j), within a few percent of 1 for
    every sensor, so the temporal weights are nearly uniform and the weighted update is the
    normal average to within 0.1%, not better (here it is 0.003% worse).
    """
    weighted = final_rmse(paper_run, "design1-weighted").mean()
    normal = final_rmse(paper_run, "design1-normal").mean()
    assert abs(weighted / normal - 1.0) < 1e-3


@pytest.mark.slow
def test_ratio_filter_beats_both_paper_designs_for_every_sensor(paper_run: ReferenceResult) -> None:
    ratio = final_rmse(paper_run, "ratio-weighted")
    for paper in ("design1-weighted", "design1-normal", "design2-weighted", "design2-normal"):
        assert np.all(ratio < final_rmse(paper_run, paper)), paper


@pytest.mark.slow
def test_ratio_filter_mean_rmse_is_within_1_5x_of_centralized(paper_run: ReferenceResult) -> None:
    central = paper_run.metrics.centralized_rmse[-1]
    assert central > 0
    assert final_rmse(paper_run, "ratio-weighted").mean() < 1.5 * central


@pytest.mark.slow
def test_every_variant_has_a_map_for_every_sensor(paper_run: ReferenceResult) -> None:
    n, c = paper_run.scenario.sensors.count, paper_run.scenario.grid.n_cells
    assert set(paper_run.maps) == {*VARIANTS, STREAM}
    for v in (*VARIANTS, STREAM):
        assert paper_run.maps[v].shape == (n, c)
        assert paper_run.confidence[v].shape == (n, c)
        assert np.isfinite(final_rmse(paper_run, v)).all()


def test_only_the_maps_the_scenario_asks_for_are_made() -> None:
    default = run_reference(Scenario(ticks=5), metrics_every=0)
    assert set(default.maps) == set(default.confidence) == {STREAM}
    paper = Scenario.model_validate({"ticks": 5, "consensus": {"maps": ["design2"]}})
    assert set(run_reference(paper, metrics_every=0).maps) == {
        "design2-weighted",
        "design2-normal",
    }


@pytest.mark.slow
def test_a_seeded_run_is_reproducible_with_and_without_loss() -> None:
    sc = Scenario.model_validate(
        {
            "seed": 5,
            "ticks": 120,
            "radio": {"loss": {"model": "gilbert_elliott"}},
            "consensus": {"maps": "all"},
        }
    )
    a = run_reference(sc, with_loss=True, metrics_every=0)
    b = run_reference(sc, with_loss=True, metrics_every=0)
    clean = run_reference(sc, with_loss=False, metrics_every=0)
    assert a.frames_lost > 0.1 * a.frames_sent, "the loss pattern lost nothing"
    assert clean.frames_lost == 0
    for v in VARIANTS:
        assert np.array_equal(a.maps[v], b.maps[v], equal_nan=True)
    assert not np.array_equal(
        a.maps["ratio-weighted"], clean.maps["ratio-weighted"], equal_nan=True
    )
