"""The sensors' motion (eq 31) and where they start: the world's physics."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from coopsense.broker_sim.streams import Stream, uniform
from coopsense.protocol.scenario import Scenario

FloatArray = NDArray[np.float64]


def integrate(
    q: FloatArray, p: FloatArray, u: FloatArray, dt: float
) -> tuple[FloatArray, FloatArray]:
    """Double integrator q' = p, p' = u (eq 31), exact for u held constant over the step."""
    return q + p * dt + 0.5 * u * dt * dt, p + u * dt


PAPER_ROW = 5  # the paper's start square: 20 sensors, 5 to a row


def start_spacing(scenario: Scenario) -> float:
    """The start lattice's spacing: `start_spacing`, or at least d for more than 5 to a row."""
    s = scenario.sensors
    if math.ceil(math.sqrt(s.count)) <= PAPER_ROW:
        return s.start_spacing
    return max(s.start_spacing, scenario.lattice_distance)


def start_offsets(scenario: Scenario) -> FloatArray:
    """(n, 2): each sensor's place in the start square, from its corner, before the jitter:
    row by row, ceil(sqrt(n)) to a row, `start_spacing` apart (the cell's middle)."""
    ids = np.arange(scenario.sensors.count)
    per_row = math.ceil(math.sqrt(scenario.sensors.count))
    spacing = start_spacing(scenario)
    return np.column_stack([spacing * (0.5 + ids % per_row), spacing * (0.5 + ids // per_row)])


def initial_state(scenario: Scenario) -> tuple[FloatArray, FloatArray]:
    """Positions on a jittered square lattice at the start corner, at rest.

    Row by row, ceil(sqrt(n)) to a row, spacing `start_spacing`, each coordinate moved by a
    uniform draw in [-jitter, jitter] from (seed, sensor, axis) alone, so any process can place
    any sensor; in 3-D the lattice lies at height 0 before the jitter.

    A square of more than PAPER_ROW (the paper's 5) to a row is spread to at least the lattice
    distance d: a start squeezed below d puts the bump weights a_ij (eq 38) near 1, and the
    velocity consensus (eq 34) of a square lattice with an interior (Laplacian eigenvalue up to
    8 a_ij) is unstable at the step dt; at 0.8 d a start of 100 sensors flew apart within 10
    ticks. The paper's 5 x 4 square is mostly rim and spreads out before that can grow.
    """
    s = scenario.sensors
    ids = np.arange(s.count)
    offsets = start_offsets(scenario)
    q = np.zeros((s.count, s.dims))
    q[:, 0] = s.start_corner[0] + offsets[:, 0]
    q[:, 1] = s.start_corner[1] + offsets[:, 1]
    draw = uniform(scenario.seed, Stream.START, ids[:, None], np.arange(s.dims)[None, :])
    q += s.start_jitter * (2.0 * draw - 1.0)
    return q, np.zeros_like(q)
