"""The radio's loss models, as pure deterministic functions of (seed, tick, round, link).

The radio and the reference simulation hold one `LossModel` each and ask it about the same
transmissions, so they lose the same frames. Bernoulli and distance losses are stateless; the
Gilbert-Elliott chain of each directed link advances once per transmission attempted on it
(the state before the draw decides the loss, then the chain steps), so both holders must ask
about every attempted transmission, in any order within a round.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from coopsense.broker_sim.streams import Stream, uniform
from coopsense.protocol.scenario import LossSpec

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


class LossModel:
    """Decides which deliveries are lost. `bad` holds Gilbert-Elliott link states."""

    def __init__(self, spec: LossSpec, seed: int, comm_range: float) -> None:
        self.spec = spec
        self.seed = seed
        self.comm_range = comm_range
        # Gilbert-Elliott: each directed link's state (src, dst), grown to the ids seen
        self.bad = np.zeros((0, 0), dtype=bool)

    def loss_probability(self, src: IntArray, dst: IntArray, dist: FloatArray) -> FloatArray:
        """Probability that each delivery is lost, before the draw (GE: by link state)."""
        s = self.spec
        if s.model == "bernoulli":
            return np.full(len(src), s.p)
        if s.model == "distance":
            return np.clip(s.p * (dist / self.comm_range) ** s.exponent, 0.0, 1.0)
        if s.model == "gilbert_elliott":
            self._grow(src, dst)
            return np.where(self.bad[src, dst], s.loss_bad, s.loss_good)
        return np.zeros(len(src))

    def delivered(
        self, tick: int, round_: int, src: IntArray, dst: IntArray, dist: FloatArray
    ) -> BoolArray:
        """Which of these transmissions (each attempted once this round) arrive."""
        if self.spec.model == "none" or len(src) == 0:
            return np.ones(len(src), dtype=bool)
        lost_p = self.loss_probability(src, dst, dist)
        u = uniform(self.seed, Stream.LOSS, tick, round_, src, dst)
        if self.spec.model == "gilbert_elliott":
            self._step_chains(tick, round_, src, dst)
        return np.asarray(u >= lost_p, dtype=bool)

    def _step_chains(self, tick: int, round_: int, src: IntArray, dst: IntArray) -> None:
        """Each link's chain steps once (a link is attempted once a round): bad stays bad
        unless the draw says it recovers, good turns bad if the draw says so."""
        s = self.spec
        u = uniform(self.seed, Stream.GILBERT_ELLIOTT, tick, round_, src, dst)
        was_bad = self.bad[src, dst]
        self.bad[src, dst] = np.where(was_bad, u >= s.p_bad_to_good, u < s.p_good_to_bad)

    def _grow(self, src: IntArray, dst: IntArray) -> None:
        """Room for the links of every id seen (a new link starts good)."""
        top = int(max(src.max(initial=-1), dst.max(initial=-1))) + 1
        if top > len(self.bad):
            grown = np.zeros((top, top), dtype=bool)
            grown[: len(self.bad), : len(self.bad)] = self.bad
            self.bad = grown

    @property
    def mean_loss(self) -> float:
        """Long-run loss rate of a link (GE: stationary mix of the two states)."""
        s = self.spec
        if s.model in ("bernoulli", "distance"):
            return s.p
        if s.model == "gilbert_elliott":
            denom = s.p_good_to_bad + s.p_bad_to_good
            pi_bad = s.p_good_to_bad / denom if denom > 0 else 0.0
            return pi_bad * s.loss_bad + (1 - pi_bad) * s.loss_good
        return 0.0
