"""The streaming running-sums filter over the whole paper mission (DESIGN.md §3.4)."""

import numpy as np
import pytest

from coopsense.agents.fusion import STREAM
from coopsense.broker_sim.reference import ReferenceResult, run_reference
from coopsense.protocol.scenario import Scenario

pytestmark = pytest.mark.slow


def mission(
    loss: dict[str, object], quiet: int = 40, tolerance: float | None = None
) -> ReferenceResult:
    consensus: dict[str, object] = {"quiet_ticks": quiet, "maps": "all"}
    if tolerance is not None:
        # whole frames: under the default budget, pushing every cell every round cuts
        # nearly every frame, and 40 quiet ticks settle to 1.9e-6, not 1e-9 (DESIGN.md §3.7)
        consensus |= {"push_tolerance": tolerance, "frame_bytes": None}
    sc = Scenario.model_validate({"consensus": consensus, "radio": {"loss": loss}})
    return run_reference(sc, with_loss=True, metrics_every=25)


@pytest.fixture(scope="module")
def clean() -> ReferenceResult:
    """Plain running-sums consensus (push tolerance 0: every cell with mass mixes every
    round), so that the quiet ticks bring every map onto the centralized one exactly."""
    return mission({"model": "none"}, tolerance=0.0)


@pytest.fixture(scope="module")
def clean_held() -> ReferenceResult:
    """The default push rule: converged cells hold their mass."""
    return mission({"model": "none"})


@pytest.fixture(scope="module")
def bernoulli() -> ReferenceResult:
    return mission({"model": "bernoulli", "p": 0.3})


@pytest.fixture(scope="module")
def bursty() -> ReferenceResult:
    return mission({"model": "gilbert_elliott", "p_good_to_bad": 0.1, "p_bad_to_good": 0.3})


def ratio_to_centralized(r: ReferenceResult, variant: str) -> np.ndarray:
    return r.metrics.rmse[variant][-1] / r.metrics.centralized_rmse[-1]


def test_without_loss_every_sensor_ends_on_the_centralized_map(clean: ReferenceResult) -> None:
    est = clean.maps[STREAM]
    scale = np.nanmax(np.abs(clean.centralized))
    assert np.all(np.abs(est - clean.centralized) <= 1e-9 * scale)
    assert clean.metrics.stranded_fraction[-1] == 0.0


def test_with_the_push_rule_every_sensor_ends_within_its_tolerance_of_the_centralized_map(
    clean_held: ReferenceResult,
) -> None:
    """A held cell's estimate agrees with its last push within tolerance x the spread of the
    sensor's estimates, so the maps settle there, not at 1e-9."""
    sc = clean_held.scenario
    spread = np.nanmax(clean_held.centralized) - np.nanmin(clean_held.centralized)
    gap = np.abs(clean_held.maps[STREAM] - clean_held.centralized)
    assert gap.max() <= 10 * sc.consensus.push_tolerance * spread
    assert gap.max() > 1e-12  # the rule did hold mass: it is not tolerance 0 in disguise


@pytest.mark.parametrize("run", ["clean", "bernoulli", "bursty"])
def test_mass_is_conserved_at_every_checkpoint(run: str, request: pytest.FixtureRequest) -> None:
    result: ReferenceResult = request.getfixturevalue(run)
    assert len(result.metrics.stream_mass_error) > 10
    assert max(result.metrics.stream_mass_error) < 1e-9


def test_at_30_percent_loss_every_sensor_is_within_1_percent_of_centralized(
    bernoulli: ReferenceResult,
) -> None:
    assert bernoulli.frames_lost > 0.25 * bernoulli.frames_sent
    assert np.all(ratio_to_centralized(bernoulli, STREAM) < 1.01)


def test_under_bursty_loss_every_sensor_is_within_1_percent_of_centralized(
    bursty: ReferenceResult,
) -> None:
    assert bursty.frames_lost > 0.15 * bursty.frames_sent
    assert np.all(ratio_to_centralized(bursty, STREAM) < 1.01)
    assert bursty.metrics.stranded_fraction[-1] < 0.01


@pytest.mark.parametrize("run", ["bernoulli", "bursty"])
def test_dead_links_are_taken_back_so_little_stays_stranded(
    run: str, request: pytest.FixtureRequest
) -> None:
    result: ReferenceResult = request.getfixturevalue(run)
    stranded = np.array(result.metrics.stranded_fraction)
    # links did die (something was stranded on the way), and their rest came back
    assert stranded.max() > 0
    assert stranded[-1] < 0.01


def test_the_paper_filters_and_the_per_tick_ratio_drift_under_loss(
    clean: ReferenceResult, bernoulli: ReferenceResult
) -> None:
    for variant in ("design2-weighted", "ratio-weighted"):
        assert (
            ratio_to_centralized(bernoulli, variant).mean()
            > ratio_to_centralized(clean, variant).mean()
        )
    assert ratio_to_centralized(bernoulli, "ratio-weighted").mean() > 1.5
