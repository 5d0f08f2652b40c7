"""How a benchmark's figures grow: least-squares fits over the sizes it ran."""

from __future__ import annotations

import math


def power_law_exponent(xs: list[float], ys: list[float]) -> float:
    """Exponent k of y ~ x^k, least squares in log-log (0 when the xs do not vary)."""
    lx, ly = [math.log(x) for x in xs], [math.log(y) for y in ys]
    mx, my = sum(lx) / len(lx), sum(ly) / len(ly)
    den = sum((a - mx) ** 2 for a in lx)
    return sum((a - mx) * (b - my) for a, b in zip(lx, ly, strict=True)) / den if den else 0.0


def linear_slope(xs: list[float], ys: list[float]) -> float:
    """Least-squares slope of y against x (0 with fewer than two points or constant xs)."""
    if len(xs) < 2:
        return 0.0
    mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
    den = sum((a - mx) ** 2 for a in xs)
    return sum((a - mx) * (b - my) for a, b in zip(xs, ys, strict=True)) / den if den else 0.0
