"""The metrics of DESIGN.md §3.9, with the names and definitions used everywhere.

A cell a sensor holds no estimate of (NaN in its map) counts as estimate 0 in its map RMSE:
no knowledge is no map, and a filter is not rewarded for knowing fewer cells.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coopsense.broker_sim.geometry import pairs_within

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


def map_rmse(estimate: FloatArray, truth: FloatArray, observed: BoolArray) -> FloatArray:
    """Per-sensor map RMSE over the cells the swarm observed at least once.

    `estimate` is (n, C) (or (C,) for one map); NaN counts as 0.
    """
    if not observed.any():
        return np.zeros(estimate.shape[:-1])
    err = np.nan_to_num(estimate[..., observed], nan=0.0) - truth[observed]
    return np.asarray(np.sqrt(np.mean(err * err, axis=-1)), dtype=np.float64)


def max_difference(a: FloatArray, b: FloatArray) -> float:
    """max |a - b| over every entry of two maps of one shape, NaN (unknown) counting as 0."""
    if not a.size:
        return 0.0
    return float(np.max(np.abs(np.nan_to_num(a, nan=0.0) - np.nan_to_num(b, nan=0.0))))


def max_error(estimate: FloatArray, truth: FloatArray, observed: BoolArray) -> FloatArray:
    """Per-sensor max |E_i^k - F^k| over the observed cells (NaN counts as 0)."""
    if not observed.any():
        return np.zeros(estimate.shape[:-1])
    err = np.abs(np.nan_to_num(estimate[..., observed], nan=0.0) - truth[observed])
    return np.asarray(np.max(err, axis=-1), dtype=np.float64)


def disagreement(estimate: FloatArray, observed: BoolArray) -> float:
    """max over sensors and observed cells of |E_i^k - mean_j E_j^k| (NaNs left out)."""
    sub = estimate[:, observed]
    known = ~np.isnan(sub)
    cols = known.any(axis=0)
    if not cols.any():
        return 0.0
    sub, known = sub[:, cols], known[:, cols]
    mean = np.nansum(sub, axis=0) / known.sum(axis=0)
    return float(np.nanmax(np.abs(sub - mean)))


def coverage(observed: BoolArray) -> float:
    """Fraction of cells observed at least once."""
    return float(observed.mean())


def component_labels(n: int, i: IntArray, j: IntArray) -> IntArray:
    """Connected-component label (smallest member) of each node, by min-label propagation."""
    label = np.arange(n)
    while True:
        new = label.copy()
        np.minimum.at(new, i, label[j])
        np.minimum.at(new, j, label[i])
        new = new[new]
        if np.array_equal(new, label):
            return label
        label = new


def largest_component_fraction(n: int, i: IntArray, j: IntArray) -> float:
    """Size of the largest connected component over n."""
    return float(np.bincount(component_labels(n, i, j)).max() / n)


def algebraic_connectivity(n: int, i: IntArray, j: IntArray) -> float:
    """Second-smallest eigenvalue of the graph Laplacian (0 when disconnected)."""
    if n < 2:
        return 0.0
    lap = np.zeros((n, n))
    np.add.at(lap, (i, j), -1.0)
    np.add.at(lap, (j, i), -1.0)
    lap[np.diag_indices(n)] = -lap.sum(axis=1)
    return float(np.linalg.eigvalsh(lap)[1])


def lattice_deviation_energy(q: FloatArray, i: IntArray, j: IntArray, d: float) -> float:
    """sum over neighbour pairs of (||q_j - q_i|| - d)^2 / (edges + 1) (Olfati-Saber 2006)."""
    dist = np.linalg.norm(q[j] - q[i], axis=1)
    return float(np.sum((dist - d) ** 2) / (len(i) + 1))


def min_distance(q: FloatArray, r: float) -> float:
    """Smallest inter-sensor distance, searched within r (inf if no two sensors are that near)."""
    i, j = pairs_within(q, r)
    if len(i) == 0:
        return float("inf")
    return float(np.min(np.linalg.norm(q[j] - q[i], axis=1)))


def tracking_error(q: FloatArray, q_t: FloatArray) -> float:
    """||mean(q) - q_t||."""
    return float(np.linalg.norm(q.mean(axis=0) - q_t))


@dataclass(frozen=True)
class Formation:
    """The flock's shape at one instant: connectivity, spacing, tracking (DESIGN.md §3.9)."""

    largest_component: float
    algebraic_connectivity: float
    min_distance: float
    tracking_error: float
    lattice_energy: float


def formation(q: FloatArray, q_t: FloatArray, r: float, d: float) -> Formation:
    """Every formation metric of positions q (communication range r, lattice distance d)."""
    i, j = pairs_within(q, r)
    return Formation(
        largest_component=largest_component_fraction(len(q), i, j),
        algebraic_connectivity=algebraic_connectivity(len(q), i, j),
        min_distance=float(np.min(np.linalg.norm(q[j] - q[i], axis=1))) if len(i) else math.inf,
        tracking_error=tracking_error(q, q_t),
        lattice_energy=lattice_deviation_energy(q, i, j, d),
    )


def living_formations(
    trajectory: FloatArray, leader: FloatArray, alive: BoolArray, r: float, d: float
) -> list[Formation | None]:
    """The formation of the sensors in the mission at each tick t < len(alive): of the
    positions trajectory[t][alive[t]] against the leader's leader[t], None at a tick with no
    sensor in it. A sensor out of the mission (killed, gone; crash-stopped where it was) is
    not part of the flock's shape, and is counted apart."""
    shapes: list[Formation | None] = []
    for t, living in enumerate(alive):
        q = trajectory[t][living]
        shapes.append(formation(q, leader[t], r, d) if len(q) else None)
    return shapes
