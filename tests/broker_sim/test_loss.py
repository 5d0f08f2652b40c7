import numpy as np
import pytest

from coopsense.broker_sim.loss import LossModel
from coopsense.protocol.scenario import LossSpec


def links(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    src = np.arange(n, dtype=np.int64)
    return src, (src + 1) % n, np.full(n, 0.6)


def test_no_loss_delivers_everything() -> None:
    src, dst, dist = links(100)
    assert LossModel(LossSpec(), 0, 1.2).delivered(0, 0, src, dst, dist).all()


@pytest.mark.parametrize("p", [0.1, 0.3, 0.5])
def test_bernoulli_drops_at_the_configured_rate(p: float) -> None:
    model = LossModel(LossSpec(model="bernoulli", p=p), 3, 1.2)
    src, dst, dist = links(1000)
    lost = np.mean([~model.delivered(t, 1, src, dst, dist) for t in range(50)])
    # 50,000 Bernoulli draws: sd = sqrt(p(1-p)/50000) <= 0.0023; 5 sd tolerance
    assert abs(lost - p) < 5 * np.sqrt(p * (1 - p) / 50_000)


def test_loss_is_a_pure_function_of_seed_tick_round_and_link() -> None:
    spec = LossSpec(model="bernoulli", p=0.3)
    src, dst, dist = links(500)
    a = LossModel(spec, 9, 1.2).delivered(4, 2, src, dst, dist)
    b = LossModel(spec, 9, 1.2).delivered(4, 2, src[::-1], dst[::-1], dist)[::-1]
    assert np.array_equal(a, b)
    assert not np.array_equal(a, LossModel(spec, 9, 1.2).delivered(4, 3, src, dst, dist))


def test_distance_loss_grows_with_distance() -> None:
    model = LossModel(LossSpec(model="distance", p=0.8, exponent=2), 0, 1.0)
    src, dst, _ = links(20_000)
    near = ~model.delivered(0, 0, src, dst, np.full(20_000, 0.25))
    far = ~model.delivered(1, 0, src, dst, np.full(20_000, 1.0))
    assert abs(near.mean() - 0.8 * 0.25**2) < 0.01
    assert abs(far.mean() - 0.8) < 0.02


def test_gilbert_elliott_is_bursty_with_the_stationary_mean() -> None:
    spec = LossSpec(model="gilbert_elliott", p_good_to_bad=0.1, p_bad_to_good=0.3)
    model = LossModel(spec, 1, 1.2)
    src, dst, dist = links(200)
    lost = np.array([~model.delivered(t, 0, src, dst, dist) for t in range(400)])
    assert model.mean_loss == pytest.approx(0.25)
    assert abs(lost.mean() - 0.25) < 0.02
    # bursts: after a loss, the next loss on the link is far likelier than the mean
    after_loss = lost[1:][lost[:-1]].mean()
    assert after_loss > 0.6
