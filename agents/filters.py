"""One tick of each spatial filter, as state that advances one consensus round at a time.

The reference simulation holds the whole swarm's entries and takes the neighbours' values from
its own arrays; a sensor node holds its own entries and takes them from the frames it received.
Both drive the same classes, which is what makes the emulator equal the reference.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.consensus import (
    consensus_step,
    design1_weights,
    design2_self_weights,
    design2_weights,
    metropolis_weights,
    ratio_estimate,
    self_weights,
)
from coopsense.agents.edges import Groups

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


class PaperConsensus:
    """CF1 under both weight designs, each followed by its CF2 (eqs 7-27), over entries.

    Entries are the tick's (sensor, cell) observations of the sensors this instance updates;
    edge-entry e carries a neighbour's entry to entry dst[e] (sorted by dst, then by source
    sensor). The edge set is fixed for the tick (the links heard in the beacon round); a round
    whose frame on a link is lost leaves that link's terms out. The four filters advance
    together as the columns of `state`: x of design 1, its y, x of design 2, its y.
    """

    def __init__(
        self,
        value: FloatArray,
        variance: FloatArray,
        degree: FloatArray,
        dst: IntArray,
        v_src: FloatArray,
        c1w: float,
        c2w: float,
    ) -> None:
        n = len(value)
        self.dst, self.n, self.degree = dst, n, degree
        # design 1: eqs 14-16, over all the links heard in the beacon round
        self.w1 = design1_weights(variance[dst], v_src, c1w)
        w1_self = self_weights(dst, self.w1, n)
        # design 2: eqs 20-22
        w2_self = design2_self_weights(variance, c2w)
        self.w2 = design2_weights(w2_self[dst], degree[dst])
        # CF2 starts from y_i(0) = w_ii of its CF1 design (eq 26)
        self.state = np.column_stack([value, w1_self, value, w2_self])
        # what a round with every link heard reuses: its groups, degrees and design weights
        self._all = Groups(dst, n)
        self._deg_dst = degree[dst]
        self._weights = np.zeros((len(dst), 4))
        self._weights[:, 0] = self.w1
        self._weights[:, 2] = self.w2

    def step(self, keep: BoolArray | None, state_src: FloatArray, deg_src: FloatArray) -> None:
        """One iteration l -> l+1 of eqs 7 and 26 for both designs.

        `keep` marks the edge-entries whose link was heard this round (None: all);
        `state_src` and `deg_src` hold, one row each, the kept edge-entries' source state and
        per-cell degree |N_j^k| (a sensor learns its neighbours' degrees from their frames,
        so the Metropolis weights of eq 27 are formed per round from what arrived).
        """
        if keep is None or keep.all():
            groups, deg_dst, weights = self._all, self._deg_dst, self._weights.copy()
        else:
            dst = self.dst[keep]
            groups, deg_dst, weights = Groups(dst, self.n), self.degree[dst], self._weights[keep]
        # the columns (w1, wm, w2, wm), as np.column_stack would lay them out
        wm = metropolis_weights(deg_dst, deg_src)
        weights[:, 1] = wm
        weights[:, 3] = wm
        self.state = consensus_step(self.state, groups, state_src, weights)

    def results(self) -> tuple[tuple[FloatArray, FloatArray], tuple[FloatArray, FloatArray]]:
        """((E, W) of design 1, (E, W) of design 2): x(L) and y(L) of Algorithm 1, step 2."""
        s = self.state
        return (s[:, 0], s[:, 1]), (s[:, 2], s[:, 3])


class RatioConsensus:
    """Ratio consensus (DESIGN.md §3.3): Metropolis average consensus on a = w m and on b = w.

    w = 1/V for an observer, 0 for a non-observer, which relays. `state` is (rows, cells, 2)
    holding (a, b); rows are sensors (or one sensor), edges are sensor links (sorted by dst)
    with Metropolis weights on the sensors' radio degrees. a_i / b_i converges to the exact
    weighted average of eq 8.
    """

    def __init__(self, state: FloatArray, dst: IntArray, degree: FloatArray) -> None:
        self.state = state
        self.dst, self.degree = dst, degree
        # what a round with every link heard reuses
        self._all = Groups(dst, len(state))
        self._deg_dst = degree[dst]

    @staticmethod
    def mass(value: FloatArray, variance: FloatArray) -> FloatArray:
        """(a, b) = (m / V, 1 / V) of a set of readings, as the last axis."""
        return np.stack([value / variance, 1.0 / variance], axis=-1)

    def step(self, keep: BoolArray | None, state_src: FloatArray, deg_src: FloatArray) -> None:
        """One iteration over the links heard (`keep`; None: all), given their sources'
        state and radio degree |N_j| (eq 27), one row each."""
        if keep is None or keep.all():
            groups, deg_dst = self._all, self._deg_dst
        else:
            dst = self.dst[keep]
            groups, deg_dst = Groups(dst, len(self.state)), self.degree[dst]
        w = metropolis_weights(deg_dst, deg_src)
        self.state = consensus_step(self.state, groups, state_src, w)

    def results(self) -> tuple[FloatArray, FloatArray]:
        """(E, W) = (a / b, b): the spatial estimate and its confidence (NaN, 0 without mass)."""
        return ratio_estimate(self.state[..., 0], self.state[..., 1]), self.state[..., 1]
