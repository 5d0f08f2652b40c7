"""The spatial consensus filters (eqs 7-27) and the ratio filter (DESIGN.md §3.3), sans-IO.

Everything works on *entries* and *edge-entries*. An entry is one value held by one sensor (its
estimate of one cell, say); an edge-entry (src, dst) says that entry dst hears entry src, with a
weight w. The reference simulation builds these for the whole swarm; a sensor node builds them
for itself and its neighbours and fills the src values from the frames it received. Both call
the same step, so the emulator and the reference compute the same numbers in the same order.

Which sensors take part at a cell (the paper leaves it open, DESIGN.md §2.6): in the paper's
filters a sensor takes part in cell k's consensus at tick t only if it observes k, and its
neighbours there are its radio neighbours that observe k too. A sensor that does not observe k
holds no measurement m_i^k (eq 3 makes it 0, which would drag the average to 0), so it neither
feeds nor follows that cell's consensus, and its map of k is left unchanged for the tick. A cell
that no sensor observes gets no consensus at all. The ratio filter instead lets every sensor
relay every cell: a non-observer starts with zero mass (a_i = b_i = 0), so it adds nothing and
biases nothing, and relaying carries precise readings further in L rounds.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.edges import Groups, sum_by_dst

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def consensus_step(x: FloatArray, groups: Groups, x_src: FloatArray, w: FloatArray) -> FloatArray:
    """One iteration of eq 7 (and eq 26), x_i <- w_ii x_i + sum_j w_ij x_j.

    w_ii = 1 - sum_j w_ij (eqs 13-14) is taken over the edges given, so a lost frame, whose
    edge the caller leaves out, is the same as the receiver using its own value in place of
    the neighbour's. `x_src[e]` is the value of edge-entry e's source, `groups` groups the
    edge-entries by destination; `w` has one row per edge-entry and broadcasts.
    """
    w_self = 1.0 - groups.sum(w)
    w_b = w.reshape(w.shape + (1,) * (x.ndim - w.ndim))
    return w_self.reshape(w_self.shape + (1,) * (x.ndim - w.ndim)) * x + groups.sum(w_b * x_src)


def self_weights(dst: IntArray, w: FloatArray, n: int) -> FloatArray:
    """w_ii = 1 - sum_{j in N_i} w_ij (eq 14)."""
    return 1.0 - sum_by_dst(dst, w, n)


def design1_weights(v_dst: FloatArray, v_src: FloatArray, c1w: float) -> FloatArray:
    """Edge weights of design 1, w_ij = c_1^w / (V_i + V_j) (eq 15)."""
    return c1w / (v_dst + v_src)


def design2_self_weights(v: FloatArray, c2w: float) -> FloatArray:
    """Vertex weights of design 2, w_ii = c_2^w / V_i (eq 21)."""
    return c2w / v


def design2_weights(w_self_dst: FloatArray, deg_dst: FloatArray) -> FloatArray:
    """Edge weights of design 2, w_ij = (1 - w_ii) / |N_i| (eq 20)."""
    return (1.0 - w_self_dst) / deg_dst


def metropolis_weights(deg_dst: FloatArray, deg_src: FloatArray) -> FloatArray:
    """Metropolis weights w_ij = 1 / (1 + max(|N_i|, |N_j|)) (eq 27)."""
    return 1.0 / (1.0 + np.maximum(deg_dst, deg_src))


def design1_bound(c_v: float, sensing_range: float, degree: int) -> float:
    """Bound (19) on c_1^w for |N_i| = degree, equal sensing ranges."""
    return 2.0 * c_v / (sensing_range**2 * max(degree, 1))


def design2_bound(c_v: float, sensing_range: float) -> float:
    """Bound (24) on c_2^w."""
    return c_v / sensing_range**2


def ratio_estimate(a: FloatArray, b: FloatArray) -> FloatArray:
    """Ratio consensus estimate a_i / b_i (DESIGN.md §3.3); NaN where no mass has arrived."""
    out = np.full(np.shape(a), np.nan)
    np.divide(a, b, out=out, where=b > 0)
    return out
