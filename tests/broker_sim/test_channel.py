"""broker_sim/channel.py: a receiver's share of the air, against a plain walk of DESIGN.md §4.5's
rule (each receiver's frames in the order of their draws; those that end within its phase's
bytes get through), and the real-time airtime."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopsense.broker_sim.channel import Airtime, carried, phase_bytes
from coopsense.broker_sim.streams import Stream, uniform
from coopsense.protocol.scenario import Scenario


def walked(
    seed: int,
    tick: int,
    round_: int,
    src: list[int],
    dst: list[int],
    size: list[int],
    budget: float,
) -> list[bool]:
    """The rule, one receiver at a time: its frames sorted by their draw, sent one after the
    other; a frame gets through if the bytes sent up to its end fit the budget."""
    ok = [False] * len(src)
    for receiver in set(dst):
        mine = [k for k in range(len(src)) if dst[k] == receiver]
        draw = {
            k: float(uniform(seed, Stream.CHANNEL, tick, round_, src[k], receiver)[0]) for k in mine
        }
        on_air = 0
        for k in sorted(mine, key=lambda k: draw[k]):
            on_air += size[k]
            ok[k] = on_air <= budget
    return ok


links = st.lists(
    st.tuples(st.integers(0, 7), st.integers(0, 7), st.integers(0, 600)), max_size=40
).map(lambda xs: sorted({(s, d): b for s, d, b in xs if s != d}.items()))


@settings(max_examples=200, deadline=None)
@given(links, st.integers(0, 2**40), st.integers(0, 99), st.integers(0, 5), st.floats(0, 2000))
def test_carried_is_the_rule_and_never_more_than_a_receivers_share(
    pairs: list[tuple[tuple[int, int], int]], seed: int, tick: int, round_: int, budget: float
) -> None:
    src = [s for (s, _), _ in pairs]
    dst = [d for (_, d), _ in pairs]
    size = [b for _, b in pairs]
    got = carried(
        seed, tick, round_, (np.array(src, dtype=np.int64), np.array(dst, dtype=np.int64)),
        np.array(size, dtype=np.int64), budget,
    )  # fmt: skip
    assert got.tolist() == walked(seed, tick, round_, src, dst, size, budget)
    for receiver in set(dst):
        assert (
            sum(b for b, d, ok in zip(size, dst, got, strict=True) if d == receiver and ok)
            <= budget
        )
    assert not any(ok for b, ok in zip(size, got, strict=True) if b > budget)  # never sent whole


def test_a_receiver_that_hears_more_than_its_share_gets_some_and_loses_the_rest() -> None:
    src = np.array([1, 2, 3, 4, 0, 2], dtype=np.int64)
    dst = np.array([0, 0, 0, 0, 1, 1], dtype=np.int64)
    size = np.full(6, 100, dtype=np.int64)
    got = carried(7, 3, 1, (src, dst), size, 250.0)
    assert got[:4].sum() == 2  # two of receiver 0's four frames fit 250 bytes
    assert got[4:].all()  # receiver 1's two fit: its air is its own


def test_a_phase_is_a_ticks_share_of_the_capacity() -> None:
    sc = Scenario.model_validate(
        {"radio": {"channel": {"capacity": 31250}}, "consensus": {"iterations": 4}}
    )
    # 10 ticks a second, each a beacon and 4 rounds: a fiftieth of a second a phase
    assert phase_bytes(sc) == pytest.approx(31250 / 50)
    assert phase_bytes(Scenario()) is None  # off by default


def test_in_real_time_frames_take_the_air_as_they_come_until_one_does_not_fit() -> None:
    air = Airtime(budget=300.0, capacity=1000.0)
    dst = np.array([0, 0, 1, 0, 0], dtype=np.int64)
    got = air.take(5, 1, dst, np.array([100, 150, 400, 100, 10], dtype=np.int64))
    # 0: 100, 250, then 350 > 300: cut off, and the air is taken to the phase's end
    assert got.tolist() == [True, True, False, False, False]
    assert air.take(5, 1, np.array([1]), np.array([300])).tolist() == [False]  # 1's is taken
    assert air.take(5, 2, np.array([0]), np.array([300])).tolist() == [True]  # a new phase
    assert air.delay(np.array([250])).tolist() == [0.25]
    air.forget_before(6)
    assert air.used == {}
