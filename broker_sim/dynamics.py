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


def initial_state(scenario: Scenario) -> tuple[FloatArray, FloatArray]:
    """Positions on a jittered square lattice at the start corner, at rest.

    Row by row, ceil(sqrt(n)) to a row, spacing `start_spacing`, each coordinate moved by a
    uniform draw in [-jitter, jitter] from (seed, sensor, axis) alone, so any process can place
    any sensor; in 3-D the lattice lies at height 0 before the jitter.
    """
    s = scenario.sensors
    ids = np.arange(s.count)
    per_row = math.ceil(math.sqrt(s.count))
    q = np.zeros((s.count, s.dims))
    q[:, 0] = s.start_corner[0] + s.start_spacing * (0.5 + ids % per_row)
    q[:, 1] = s.start_corner[1] + s.start_spacing * (0.5 + ids // per_row)
    draw = uniform(scenario.seed, Stream.START, ids[:, None], np.arange(s.dims)[None, :])
    q += s.start_jitter * (2.0 * draw - 1.0)
    return q, np.zeros_like(q)
