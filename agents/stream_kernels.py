"""The streaming filter's per-entry loops, compiled: one pass where numpy would make twenty.

Crediting a round's frames touches every (link, cell) a frame carries: a few hundred cells a
frame, seven or so receivers each, every round. In numpy each step over those entries (find
the cell, check the link knows it, gather rho, subtract, scatter rho, add into the row's sums)
is a pass of its own; compiled with numba they are one loop, with the same float operations in
the same order (no fast-math: every addition is the IEEE one numpy would do, in the order
written here), so the results are the bits numpy's would be. The compiled code is cached next
to this file, so a process compiles it once.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


@njit(cache=True, nogil=True)
def _credit(
    pair_row: IntArray,
    pair_slot: IntArray,
    first: IntArray,
    count: IntArray,
    cells: IntArray,
    sigma: FloatArray,
    known: BoolArray,
    rho: FloatArray,
    total: FloatArray,
    credited: FloatArray,
) -> None:  # pragma: no cover - compiled; its twin in numpy is the oracle's arithmetic
    for p in range(len(pair_row)):
        row, slot = pair_row[p], pair_slot[p]
        for q in range(first[p], first[p] + count[p]):
            cell = cells[q]
            if not known[slot, cell]:
                continue  # a cell unchanged since the link's birth credits nothing
            dy = sigma[q, 0] - rho[slot, cell, 0]
            dz = sigma[q, 1] - rho[slot, cell, 1]
            rho[slot, cell, 0] = sigma[q, 0]
            rho[slot, cell, 1] = sigma[q, 1]
            total[row, cell, 0] += dy
            total[row, cell, 1] += dz
            credited[row, 0] += dy
            credited[row, 1] += dz


def credit(
    pair_row: IntArray,
    pair_slot: IntArray,
    first: IntArray,
    count: IntArray,
    cells: NDArray[Any],
    sigma: FloatArray,
    known: BoolArray,
    rho: FloatArray,
    total: FloatArray,
    credited: FloatArray,
) -> None:
    """For each pair p (rows sorted, each row's senders in id order): credit row pair_row[p]
    with sigma - rho on the cells[q] its frame carries, q in first[p]..first[p]+count[p]-1, on
    its link `pair_slot[p]` where the link knows the cell, and set rho to sigma there.

    `total` (rows, C, 2), zero where not yet credited, gains each (row, cell)'s credits summed
    from 0 in pair order; `credited` (rows, 2) each row's. `known` and `rho` are the in-links'
    (slots, C) and (slots, C, 2)."""
    _credit(
        pair_row, pair_slot, first, count, np.asarray(cells, dtype=np.int64),
        np.ascontiguousarray(sigma), known, rho, total, credited,
    )  # fmt: skip
