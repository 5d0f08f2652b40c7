"""The centralized fusion baseline (DESIGN.md §3.2): the bar every distributed filter is held to.

A fusion centre receives every measurement and keeps, per cell, the inverse-variance weighted
mean sum(m / V) / sum(1 / V) over all measurements ever made: the best linear unbiased estimate
of a static field under the noise model of eq 5.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


class CentralizedFusion:
    """Running inverse-variance sums per cell."""

    def __init__(self, n_cells: int) -> None:
        self.information = np.zeros(n_cells)
        self.weighted_sum = np.zeros(n_cells)
        self.count = 0

    def add(self, cell: IntArray, value: FloatArray, variance: FloatArray) -> None:
        """Fold in measurements m of cells with variances V (any number per cell)."""
        n = len(self.information)
        self.weighted_sum += np.bincount(cell, weights=value / variance, minlength=n)
        self.information += np.bincount(cell, weights=1.0 / variance, minlength=n)
        self.count += len(cell)

    def estimate(self) -> FloatArray:
        """sum(m/V) / sum(1/V); NaN where nothing was measured."""
        out = np.full(len(self.information), np.nan)
        np.divide(self.weighted_sum, self.information, out=out, where=self.information > 0)
        return out

    @property
    def observed(self) -> NDArray[np.bool_]:
        return self.information > 0
