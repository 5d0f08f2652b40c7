import numpy as np

from coopsense.broker_sim.radio_model import RadioModel
from coopsense.protocol.messages import WorldState, f64, i32
from coopsense.protocol.scenario import Scenario


def scenario(loss: dict[str, object] | None = None) -> Scenario:
    return Scenario.model_validate({"sensors": {"count": 60}, "radio": {"loss": loss or {}}})


def positions(seed: int, n: int = 60) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-3, 3, size=(n, 2))


def run_round(
    radio: RadioModel, q: np.ndarray, tick: int, round_: int = 0
) -> dict[int, list[tuple[int, bytes]]]:
    ids = np.arange(len(q))
    radio.on_state(WorldState(tick=tick, ids=i32(ids), q=f64(q)))
    for s in ids.tolist():
        radio.on_frame(s, tick, round_, f"frame {s}".encode())
    assert radio.complete(tick, round_)
    return radio.deliver(tick, round_).to


def test_the_radio_never_delivers_beyond_range_and_misses_no_one_within() -> None:
    radio = RadioModel(scenario())
    r = radio.r
    delivered = 0
    for tick in range(20):
        q = positions(tick)
        to = run_round(radio, q, tick)
        for receiver, frames in to.items():
            senders = [s for s, _ in frames]
            assert receiver not in senders
            assert senders == sorted(senders)
            for s, raw in frames:
                assert np.linalg.norm(q[s] - q[receiver]) <= r
                assert raw == f"frame {s}".encode()
            within = {
                j
                for j in range(len(q))
                if j != receiver and np.linalg.norm(q[j] - q[receiver]) <= r
            }
            assert set(senders) == within
            delivered += len(senders)
    assert delivered > 1000
    assert int(radio.dropped.sum()) == 0


def test_bernoulli_drop_rate_is_as_configured() -> None:
    radio = RadioModel(scenario({"model": "bernoulli", "p": 0.3}))
    for tick in range(40):
        run_round(radio, positions(tick), tick)
    dropped, delivered = int(radio.dropped.sum()), int(radio.delivered.sum())
    attempts = dropped + delivered
    # binomial sd sqrt(p(1-p)/N) with N ~ 10^4: 5 sd is the tolerance
    assert attempts > 5000
    assert abs(dropped / attempts - 0.3) < 5 * np.sqrt(0.21 / attempts)


def test_the_radio_is_reproducible() -> None:
    sc = scenario({"model": "gilbert_elliott"})
    a, b = RadioModel(sc), RadioModel(sc)
    for tick in range(10):
        assert run_round(a, positions(tick), tick, 1) == run_round(b, positions(tick), tick, 1)
    assert int(a.dropped.sum()) > 0


def test_a_frame_before_its_state_is_held_and_a_stale_one_refused() -> None:
    radio = RadioModel(scenario())
    q = positions(0)
    radio.on_state(WorldState(tick=5, ids=i32(np.arange(60)), q=f64(q)))
    radio.on_frame(0, 6, 0, b"early")  # its tick's state is on the way
    radio.on_frame(0, 0, 0, b"stale")
    radio.on_frame(0, 5, 0, b"first")
    radio.on_frame(0, 5, 0, b"again")
    assert (6, 0) in radio.frames
    assert radio.counts == {"frame-out-of-window": 1, "duplicate-frame": 1}


def test_a_round_does_not_wait_for_a_sensor_that_has_moved_on_to_a_later_one() -> None:
    # sensor 2 dropped tick 5 half-way (a pause): it sends for tick 6 and never for (5, 1)
    radio = RadioModel(scenario())
    q = positions(1, 3)
    for tick in (5, 6):
        radio.on_state(WorldState(tick=tick, ids=i32(np.arange(3)), q=f64(q)))
    for s in (0, 1):
        radio.on_frame(s, 5, 1, b"frame")
    assert not radio.complete(5, 1)  # sensor 2 may still send for (5, 1)
    radio.on_frame(2, 5, 0, b"its frame of the round before")
    assert not radio.complete(5, 1)
    radio.on_frame(2, 6, 0, b"its beacon of the next tick")
    assert radio.complete(5, 1)
    assert not radio.complete(6, 0)  # sensors 0 and 1 have not sent for tick 6 yet


def test_a_sensor_whose_token_went_is_not_waited_for_at_that_tick_even_once_back() -> None:
    radio = RadioModel(scenario())
    q = positions(1, 3)
    radio.on_state(WorldState(tick=5, ids=i32(np.arange(3)), q=f64(q)))
    for s in (0, 1):
        radio.on_frame(s, 5, 1, b"frame")
    assert not radio.complete(5, 1)
    radio.on_presence(2, alive=False)
    radio.on_presence(2, alive=True)  # a pause shorter than the tick: back, tick 5 dropped
    assert radio.complete(5, 1)
    radio.on_state(WorldState(tick=6, ids=i32(np.arange(3)), q=f64(q)))
    for s in (0, 1):
        radio.on_frame(s, 6, 0, b"frame")
    assert not radio.complete(6, 0)  # the tick it rejoined at: waited for again


def test_partitions_cut_links_between_groups() -> None:
    radio = RadioModel(scenario())
    radio.partition = {i: i % 2 for i in range(60)}
    for receiver, frames in run_round(radio, positions(1), 0).items():
        assert all(s % 2 == receiver % 2 for s, _ in frames)
    assert int(radio.dropped.sum()) > 0


def test_a_frame_of_a_round_delivered_already_gets_its_sender_the_delivery_again() -> None:
    radio = RadioModel(scenario())
    q = np.array([[0.0, 0.0], [0.5, 0.0]])
    delivered = run_round(radio, q, 5, 1)
    again = radio.on_frame(1, 5, 1, b"frame 1")  # it never heard the round (a router away)
    assert again is not None
    assert again.to[1] == delivered[1] == [(0, b"frame 0")]
    assert radio.counts["redelivered"] == 1
    assert (5, 1) not in radio.frames  # no new round opened for it
    assert radio.on_frame(0, 5, 2, b"frame 0") is None  # a round not delivered yet: taken


def channelled(capacity: float, loss: dict[str, object] | None = None) -> Scenario:
    return Scenario.model_validate(
        {
            "sensors": {"count": 60},
            "radio": {"loss": loss or {}, "channel": {"capacity": capacity}},
        }
    )


def test_a_bounded_channel_gives_each_receiver_at_most_its_share_and_counts_the_rest() -> None:
    sc = channelled(2_000.0, {"model": "bernoulli", "p": 0.2})  # 4 frames of ~8 bytes a phase
    share = 2_000.0 / (sc.emulator.tick_rate * (1 + sc.consensus.iterations))  # DESIGN §4.5
    channelled_radio, open_radio = RadioModel(sc), RadioModel(scenario(sc.radio.loss.model_dump()))
    for tick in range(10):
        q = positions(tick)
        to = run_round(channelled_radio, q, tick)
        unbounded = run_round(open_radio, q, tick)
        for receiver, frames in to.items():
            assert sum(len(raw) for _, raw in frames) <= share
            # the channel only takes away: the loss model's draws are the same without it
            assert set(frames) <= set(unbounded[receiver])
    lost = int(channelled_radio.channel.sum())
    assert lost > 0
    assert int(channelled_radio.delivered.sum()) > lost / 10  # it does carry some
    # every delivery in range is delivered, dropped by loss, or lost to the channel: once
    in_range = int(open_radio.delivered.sum() + open_radio.dropped.sum())
    taken = channelled_radio.delivered.sum() + channelled_radio.dropped.sum() + lost
    assert int(taken) == in_range


def test_in_real_time_a_frame_takes_its_airtime_on_top_of_the_latency() -> None:
    sc = Scenario.model_validate(
        {
            "sensors": {"count": 3, "comm_range": 100.0},
            "radio": {"latency_ms": 20.0, "channel": {"capacity": 60_000.0}},
        }
    )
    radio = RadioModel(sc)  # a phase: 60000 / (10 * 6) = 1000 bytes a receiver
    q = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    radio.on_state(WorldState(tick=0, ids=i32(np.arange(3)), q=f64(q)))
    routed = radio.route(0, 1, np.array([0, 1]), np.array([600, 300]))
    assert routed is not None
    delays = dict(zip(zip(routed.src.tolist(), routed.dst.tolist(), strict=True),
                      routed.delay.tolist(), strict=True))  # fmt: skip
    assert delays[(0, 1)] == 0.02 + 600 / 60_000.0
    # receiver 2 hears 600 bytes, then 300: 900 fit its 1000
    assert (0, 2) in delays
    assert (1, 2) in delays
    later = radio.route(0, 1, np.array([2]), np.array([200]))
    assert later is not None
    # the third frame: receiver 0 has 300 of its 1000 used, receiver 1 600
    assert sorted(later.dst.tolist()) == [0, 1]
    last = radio.route(0, 1, np.array([2]), np.array([200]))  # said again: a duplicate
    assert last is not None
    assert not len(last.dst)
    assert int(radio.channel.sum()) == 0
    big = radio.route(0, 2, np.array([0]), np.array([1001]))  # more than a phase carries
    assert big is not None
    assert not len(big.dst)
    assert radio.channel.tolist() == [0, 1, 1]
