"""Sums over edge lists, shared by the consensus filters and the flocking control, and the one
order in which the streaming filter adds up what it credits."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.rows import put_rows, take_rows

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


class Groups:
    """The runs of equal values in a sorted `dst` array, found once and summed over many times.

    Within a run the rows are added in their order, so two callers that list the same edges
    in the same order (the reference simulation and a sensor node) get the same
    floating-point result.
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


def ranges(sorted_ids: IntArray, ids: IntArray) -> tuple[IntArray, IntArray]:
    """Start and count of each id's block in a sorted id array."""
    lo = np.searchsorted(sorted_ids, ids, side="left")
    hi = np.searchsorted(sorted_ids, ids, side="right")
    return lo.astype(np.int64), (hi - lo).astype(np.int64)


def expand(starts: IntArray, counts: IntArray) -> tuple[IntArray, IntArray]:
    """For blocks (start, count): (block index, position) of every element, block by block.

    Positions are start[k], start[k] + 1, ..., start[k] + count[k] - 1 for every k in turn,
    as one repeat of each block's shift plus a count (on the reference's hot path)."""
    block = np.repeat(np.arange(len(counts)), counts)
    offsets = np.cumsum(counts) - counts
    pos = np.repeat(starts - offsets, counts)
    pos += np.arange(len(pos))
    return block, pos


def add_in_order(out: FloatArray, segments: Iterable[tuple[IntArray | slice, FloatArray]]) -> None:
    """out[index] += values for each (index, values) segment in turn, no index twice within one.

    This is the one order in which the streaming filter sums credits (and reclaims): each
    element of `out` receives its terms one at a time, left to right, starting from what it
    holds. A sensor node passes one segment per sender heard, in sender order; the reference
    (broker_sim.stream_reference) adds `by_rank` slices of its links the same way, the k-th
    slice holding the k-th sender of every receiver. Floating-point addition is not
    associative, so both sides must add in the same order to agree to the last bit
    (np.add.reduceat does not promise one).
    """
    rows = out.ndim == 2 and out.shape[1] == 2 and out.flags.c_contiguous
    for index, values in segments:
        if rows and not isinstance(index, slice):  # a sensor's (C, 2) sums: the quick path
            put_rows(out, index, take_rows(out, index) + values)
        else:
            out[index] += values


def by_rank(dst: IntArray) -> list[IntArray]:
    """Positions of a sorted `dst` array by rank within their run: slice k holds the k-th
    element of every run (so no dst value twice in a slice), in dst order."""
    groups = Groups(dst, 0)
    if not len(dst):
        return []
    starts = np.repeat(groups.starts, np.diff(np.append(groups.starts, len(dst))))
    rank = np.arange(len(dst)) - starts
    order = np.argsort(rank, kind="stable")
    bounds = np.searchsorted(rank[order], np.arange(int(rank.max()) + 2))
    return [order[bounds[k] : bounds[k + 1]] for k in range(len(bounds) - 1)]
