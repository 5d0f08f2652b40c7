"""Means over seeds and their 95% intervals."""

from __future__ import annotations

import math

import pytest

from coopsense.cli.sweep.stats import Interval, mean_interval, settles, t_quantile, t_within

# Student's t, two-sided 95% (the 0.975 quantile), from the published tables
PUBLISHED = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 9: 2.262, 19: 2.093, 29: 2.045, 120: 1.980}


@pytest.mark.parametrize(("dof", "t"), PUBLISHED.items())
def test_the_quantile_is_the_published_one(dof: int, t: float) -> None:
    assert t_quantile(dof) == pytest.approx(t, abs=5e-4)


def test_the_quantile_tends_to_the_normal_one() -> None:
    assert t_quantile(10_000) == pytest.approx(1.960201, abs=1e-5)  # the published value
    assert t_quantile(10_000) > 1.959964  # above the normal quantile, as every t's is


def test_the_two_sided_probability_of_one_dof_is_the_cauchy_one() -> None:
    # t with one degree of freedom is Cauchy: P(|T| <= t) = 2 atan(t) / pi
    for t in (0.1, 1.0, 3.0, 40.0):
        assert t_within(t, 1) == pytest.approx(2 * math.atan(t) / math.pi, rel=1e-12)
    # two: P(|T| <= t) = t / sqrt(2 + t^2)
    for t in (0.1, 1.0, 3.0, 40.0):
        assert t_within(t, 2) == pytest.approx(t / math.sqrt(2 + t * t), rel=1e-12)


def test_an_interval_by_hand() -> None:
    # 1, 2, 3, 4, 5: mean 3, s = sqrt(2.5), t(4) = 2.776
    got = mean_interval([1.0, 2.0, 3.0, 4.0, 5.0])
    half = 2.776445 * math.sqrt(2.5) / math.sqrt(5)
    assert got.n == 5
    assert got.mean == 3.0
    assert got.low == pytest.approx(3 - half, rel=1e-6)
    assert got.high == pytest.approx(3 + half, rel=1e-6)


def test_missing_values_are_left_out_and_too_few_give_no_interval() -> None:
    assert mean_interval([2.0, None, math.nan]) == Interval(1, 2.0, None, None)
    assert mean_interval([]) == Interval(0, None, None, None)
    assert mean_interval([None, 1.0, 3.0]).n == 2


def test_what_an_interval_settles() -> None:
    assert settles(Interval(5, 2.0, 1.0, 3.0)) == 1
    assert settles(Interval(5, -2.0, -3.0, -1.0)) == -1
    assert settles(Interval(5, 0.5, -1.0, 2.0)) == 0
    assert settles(Interval(5, 1.5, 1.1, 1.9), bar=1.0) == 1
    assert settles(Interval(1, 2.0, None, None)) == 0
