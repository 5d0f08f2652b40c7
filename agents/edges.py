"""Sums over edge lists, shared by the consensus filters and the flocking control."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


class Groups:
    """The runs of equal values in a sorted `dst` array, found once and summed over many times.

    A run's rows are summed as numpy's reduction sums them (its first row, then the rest
    pairwise: not left to right), the same wherever the run sits among others, so a row of a
    batch gets the sums it would get alone, and two callers that list the same edges in the
    same order get the same floating-point result.
    """

    def __init__(self, dst: IntArray, n: int) -> None:
        self.dst = dst
        self.n = n
        if len(dst):
            change = np.empty(len(dst), dtype=bool)
            change[0] = True
            np.not_equal(dst[1:], dst[:-1], out=change[1:])
            self.starts = np.flatnonzero(change)
        else:
            self.starts = dst
        self.heads = dst[self.starts]
        # every row 0..n-1 heads a run: the sums need no scattering into zeros
        self.dense = (
            n > 0 and len(self.heads) == n and self.heads[0] == 0 and self.heads[-1] == n - 1
        )

    def sum(self, values: FloatArray) -> FloatArray:
        """Row sums of `values` (one row per edge) grouped by dst; shape (n, ...)."""
        if self.dense and values.dtype == np.float64:
            return np.add.reduceat(values, self.starts, axis=0)
        out = np.zeros((self.n, *values.shape[1:]))
        if len(self.dst):
            out[self.heads] = np.add.reduceat(values, self.starts, axis=0)
        return out


def sum_by_dst(dst: IntArray, values: FloatArray, n: int) -> FloatArray:
    """Row sums of `values` grouped by `dst` (sorted ascending); shape (n, ...)."""
    return Groups(dst, n).sum(values)
