"""Temporal fusion of the spatial estimates (eqs 28-30) and the normal-average baseline.

Maps are flat arrays: a node holds (C,) for its own map, the reference (n * C,) for the whole
swarm, and both update them through the same methods, indexed by cell (or sensor * C + cell).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopsense.protocol.scenario import ConsensusSpec

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
Index = NDArray[np.integer[Any]]  # cell indices, of any integer dtype

# The per-tick filters, each fused over time by `TemporalFusion` in both updates.
FILTERS = ("design1", "design2", "ratio")
UPDATES = ("weighted", "normal")
VARIANTS = tuple(f"{f}-{u}" for f in FILTERS for u in UPDATES)
# The streaming running-sums filter (agents.streaming) needs no temporal update: its mass
# already holds every measurement made.
STREAM = "stream"
MAPS = (*VARIANTS, STREAM)  # every map a sensor can hold


def maps_of(filters: Iterable[str]) -> tuple[str, ...]:
    """The maps that the filters `filters` (scenario.consensus.maps) produce, in a fixed order:
    stream first, then each per-tick filter's weighted and normal update."""
    chosen = set(filters)
    per_tick = [f"{f}-{u}" for f in ("ratio", "design1", "design2") if f in chosen for u in UPDATES]
    return (STREAM, *per_tick) if STREAM in chosen else tuple(per_tick)


def scenario_maps(
    consensus: ConsensusSpec, filters: Iterable[str] | None = None
) -> tuple[str, ...]:
    """Every map a sensor of a scenario holds: the built-in filters' (`maps_of` of `filters`,
    None: `consensus.maps`), then the user filters' (`consensus.user_maps`)."""
    return (*maps_of(consensus.maps if filters is None else filters), *consensus.user_maps)


def answer_map(filter_name: str) -> str:
    """The map of filter `filter_name` that is the answer: its weighted update, or stream."""
    return STREAM if filter_name == STREAM else f"{filter_name}-weighted"


def pick_answer(consensus: ConsensusSpec, available: Sequence[str]) -> str | None:
    """The answer map of `consensus` if it is among the maps `available`, else the first one
    (None if there are none)."""
    default = answer_map(consensus.answer)
    if default in available:
        return default
    return available[0] if available else None


def _ratio(num: FloatArray, den: FloatArray) -> FloatArray:
    out = np.full(num.shape, np.nan)
    np.divide(num, den, out=out, where=den > 0)
    return out


class TemporalFusion:
    """Both temporal updates of one consensus filter, over a flat map of `size` cells.

    Weighted average (eqs 28-30): W_bar(t) = sum of W(s) so far (eq 28), and
    E_bar(t) = (W_bar(t-1) E_bar(t-1) + W(t) E(t)) / (W_bar(t-1) + W(t)) (eq 30), kept as the
    running sums sum W E and sum W, whose ratio is eq 30 and whose first value is eq 29.
    Normal average: the plain running mean of the spatial estimates. A cell without a spatial
    estimate this tick is left out of both.
    """

    def __init__(self, size: int) -> None:
        self.weighted_num = np.zeros(size)
        self.weighted_den = np.zeros(size)
        self.normal_sum = np.zeros(size)
        self.normal_count = np.zeros(size)

    def update(self, index: Index, estimate: FloatArray, weight: FloatArray) -> None:
        """Fuse spatial estimates E(t) with confidences W(t) at distinct flat indices."""
        self.weighted_num[index] += weight * estimate
        self.weighted_den[index] += weight
        self.normal_sum[index] += estimate
        self.normal_count[index] += 1.0

    def weighted(self) -> FloatArray:
        """E_bar of eq 30; NaN where no estimate was ever made."""
        return _ratio(self.weighted_num, self.weighted_den)

    def normal(self) -> FloatArray:
        """Running mean of the spatial estimates; NaN where none was made."""
        return _ratio(self.normal_sum, self.normal_count)

    def confidence(self) -> FloatArray:
        """W_bar of eq 28, the confidence map (fig 9)."""
        return self.weighted_den.copy()
