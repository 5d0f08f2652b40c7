"""FreezeWatch on a simulated clock: a gap longer than the lease, and only that, is a freeze."""

import pytest

from coopsense.agents.freeze import FreezeWatch


def test_looks_closer_than_the_lease_are_no_freeze_however_many() -> None:
    watch = FreezeWatch(lease=2.0, now=100.0)
    assert [watch.look(100.0 + 0.5 * k) for k in range(1, 41)] == [None] * 40


def test_a_gap_longer_than_the_lease_is_told_once_with_its_length() -> None:
    watch = FreezeWatch(lease=2.0, now=10.0)
    assert watch.look(11.0) is None
    assert watch.look(17.5) == pytest.approx(6.5)
    assert watch.look(17.6) is None  # told once: the next look starts from the thaw


def test_a_gap_of_exactly_the_lease_is_not_a_freeze() -> None:
    watch = FreezeWatch(lease=2.0, now=0.0)
    assert watch.look(2.0) is None
    assert watch.look(4.000001) == pytest.approx(2.000001)


def test_a_clock_that_steps_back_is_no_freeze_and_does_not_hide_the_next_one() -> None:
    watch = FreezeWatch(lease=1.0, now=50.0)
    assert watch.look(49.0) is None
    assert watch.look(52.5) == pytest.approx(2.5)


def test_a_lease_that_is_not_positive_is_refused() -> None:
    with pytest.raises(ValueError, match="lease 0 must be above 0 s"):
        FreezeWatch(lease=0, now=0.0)
