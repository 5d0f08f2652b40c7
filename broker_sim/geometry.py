"""Neighbour search that scales: all pairs within range r, without a Python loop over pairs.

Points are sorted along x; the k-th pass compares each point with the one k places after it, and
the passes stop once no such pair is within r along x. The work is O(n * w), w the largest number
of points in an x-strip of width r, which for a flock is about sqrt(n) rather than n.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


# Up to this many points every distance is computed at once: fewer numpy calls than the passes
DENSE_UP_TO = 128


def pairs_within(q: FloatArray, r: float) -> tuple[IntArray, IntArray]:
    """Unordered pairs (i, j), i < j, with ||q_i - q_j|| <= r (eq 6), sorted by (i, j).

    Both ways of finding them compute the same squared distances, so they find the same pairs.
    """
    i, j = _pairs_dense(q, r) if len(q) <= DENSE_UP_TO else _pairs_swept(q, r)
    order = np.lexsort((j, i))
    return i[order], j[order]


def _pairs_dense(q: FloatArray, r: float) -> tuple[IntArray, IntArray]:
    """The pairs from the whole (n, n) matrix of squared distances."""
    d_sq = np.sum((q[None, :, :] - q[:, None, :]) ** 2, axis=2)  # [i, j]: of q_j - q_i
    i, j = np.nonzero(np.triu(d_sq <= r * r, 1))
    return i.astype(np.int64), j.astype(np.int64)


def _pairs_swept(q: FloatArray, r: float) -> tuple[IntArray, IntArray]:
    """The pairs from passes along x (the module docstring), in no particular order."""
    n = len(q)
    order = np.argsort(q[:, 0], kind="stable")
    qs = q[order]
    left: list[IntArray] = []
    right: list[IntArray] = []
    r_sq = r * r
    for k in range(1, n):
        dx = qs[k:, 0] - qs[:-k, 0]
        near_x = dx <= r
        if not near_x.any():
            break
        cand = np.flatnonzero(near_x)
        d_sq = np.sum((qs[cand + k] - qs[cand]) ** 2, axis=1)
        hit = cand[d_sq <= r_sq]
        left.append(order[hit])
        right.append(order[hit + k])
    if not left:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty.copy()
    a, b = np.concatenate(left), np.concatenate(right)
    return np.minimum(a, b), np.maximum(a, b)


def directed_edges(q: FloatArray, r: float) -> tuple[IntArray, IntArray]:
    """Directed edges src -> dst for every pair within r, both ways, sorted by (dst, src)."""
    i, j = pairs_within(q, r)
    src = np.concatenate([i, j])
    dst = np.concatenate([j, i])
    order = np.lexsort((src, dst))
    return src[order], dst[order]
