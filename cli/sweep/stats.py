"""Means over seeds and their 95% intervals (Student's t), and what an interval settles.

The interval of a mean of n independent seeds is mean +- t * s / sqrt(n), s the sample
standard deviation and t the 97.5% quantile of Student's t with n - 1 degrees of freedom.
The quantile is found by bisection on the t distribution's two-sided probability, which for
a whole number of degrees of freedom has a closed form (Abramowitz & Stegun 26.7.3-4): exact
to the double, and no dependency for one function.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable
from dataclasses import dataclass

LEVEL = 0.95


def t_within(t: float, dof: int) -> float:
    """P(|T| <= t) for Student's T with `dof` degrees of freedom (A&S 26.7.3, 26.7.4)."""
    theta = math.atan(t / math.sqrt(dof))
    c2 = math.cos(theta) ** 2
    if dof % 2 == 1:
        # (2/pi) (theta + sin (cos + 2/3 cos^3 + ... + (2.4...(v-3))/(1.3...(v-2)) cos^(v-2)))
        term, total = math.cos(theta), 0.0
        for k in range(1, (dof - 1) // 2 + 1):
            total += term
            term *= c2 * (2 * k) / (2 * k + 1)
        return 2.0 / math.pi * (theta + math.sin(theta) * total)
    # sin(theta) (1 + 1/2 cos^2 + (1.3)/(2.4) cos^4 + ... + (1.3...(v-3))/(2.4...(v-2)) cos^(v-2))
    term, total = 1.0, 0.0
    for k in range(1, dof // 2 + 1):
        total += term
        term *= c2 * (2 * k - 1) / (2 * k)
    return math.sin(theta) * total


@functools.cache  # a summary asks for the same few, once per row
def t_quantile(dof: int, level: float = LEVEL) -> float:
    """t such that P(|T| <= t) = level: the half-width of a `level` interval, in standard
    errors, for `dof` degrees of freedom."""
    if dof < 1:
        raise ValueError(f"Student's t needs a degree of freedom, not {dof}")
    lo, hi = 0.0, 1.0
    while t_within(hi, dof) < level:
        lo, hi = hi, 2.0 * hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        if t_within(mid, dof) < level:
            lo = mid
        else:
            hi = mid
    return hi


@dataclass(frozen=True)
class Interval:
    """A mean over `n` values with its `LEVEL` interval (None where there are too few)."""

    n: int
    mean: float | None
    low: float | None
    high: float | None


def mean_interval(values: Iterable[float | None]) -> Interval:
    """The mean of the finite values and its 95% interval (none below two values)."""
    xs = [v for v in values if v is not None and math.isfinite(v)]
    n = len(xs)
    if n == 0:
        return Interval(0, None, None, None)
    try:
        mean = math.fsum(xs) / n
    except OverflowError:  # a sum of huge ones: each divided first
        mean = math.fsum(x / n for x in xs)
    if n == 1:
        return Interval(1, mean, None, None)
    # deviations scaled by the largest, so that their squares neither overflow nor vanish
    scale = max(abs(x - mean) for x in xs) or 1.0
    s = scale * math.sqrt(math.fsum(((x - mean) / scale) ** 2 for x in xs) / (n - 1))
    half = t_quantile(n - 1) * s / math.sqrt(n)
    if not math.isfinite(half):
        return Interval(n, mean, None, None)
    return Interval(n, mean, mean - half, mean + half)


def settles(interval: Interval, bar: float = 0.0) -> int:
    """+1 if the whole interval is above `bar`, -1 if below, 0 if it holds `bar` (or there is
    no interval): whether the seeds settle which side of `bar` the mean is on."""
    if interval.low is None or interval.high is None:
        return 0
    if interval.low > bar:
        return 1
    if interval.high < bar:
        return -1
    return 0
