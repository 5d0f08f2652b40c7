"""The measurement model (eqs 3-5): which cells each sensor observes, with what noise.

Readings are sparse: an unobserved cell carries no value at all (not a zero reading). In 3-D the
distance to a cell is taken in the ground plane (x, y): a sensor observes the ground below it.
Noise is reproducible from (seed, tick, sensor, cell) alone, whatever the process layout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coopsense.broker_sim.field import cell_centres, field_values
from coopsense.broker_sim.streams import Stream, normal
from coopsense.protocol.scenario import Scenario

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class Readings:
    """All readings of one tick, sorted by (sensor, cell). V is a variance (eq 5)."""

    sensor: IntArray
    cell: IntArray
    value: FloatArray
    variance: FloatArray

    def of(self, sensor: int) -> Readings:
        """The readings of one sensor."""
        lo, hi = np.searchsorted(self.sensor, [sensor, sensor + 1])
        return Readings(
            self.sensor[lo:hi], self.cell[lo:hi], self.value[lo:hi], self.variance[lo:hi]
        )


def measurement_variance(dist_sq: FloatArray, sensing_range: float, c_v: float) -> FloatArray:
    """V = (||q_i - q_c^k||^2 + c_v) / r_s^2 (eq 5)."""
    return (dist_sq + c_v) / sensing_range**2


class Sensing:
    """Precomputed grid, truth and search stencil for one scenario."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        grid = scenario.grid
        self.centres = cell_centres(grid)
        self.truth = field_values(scenario.field, self.centres)
        self.h = np.asarray(grid.spacing)
        self.origin = np.asarray([grid.x_min, grid.y_min])
        self.shape = np.asarray([grid.cells_x, grid.cells_y])
        reach = np.ceil(scenario.sensors.sensing_range / self.h).astype(int) + 1
        ox, oy = np.meshgrid(np.arange(-reach[0], reach[0] + 1), np.arange(-reach[1], reach[1] + 1))
        self.stencil = np.column_stack([ox.ravel(), oy.ravel()])

    def observed(self, q: FloatArray) -> tuple[IntArray, IntArray, FloatArray]:
        """(sensor, cell, squared distance) of every observation ||q_i - q_c^k|| <= r_s (eq 4)."""
        xy = q[:, :2]
        base = np.rint((xy - self.origin) / self.h).astype(np.int64)
        idx = base[:, None, :] + self.stencil[None, :, :]
        inside = np.all((idx >= 0) & (idx < self.shape), axis=2)
        cell = idx[..., 1] * self.shape[0] + idx[..., 0]
        sensor = np.broadcast_to(np.arange(len(q))[:, None], cell.shape)
        sensor, cell = sensor[inside], cell[inside]
        dist_sq = np.sum((self.centres[cell] - xy[sensor]) ** 2, axis=1)
        keep = dist_sq <= self.scenario.sensors.sensing_range**2
        # already sorted by (sensor, cell): rows are sensors, and the stencil runs over y then
        # x, as cell numbers do (cell = y * cells_x + x)
        return sensor[keep], cell[keep], dist_sq[keep]

    def read(
        self, q: FloatArray, tick: int, ids: IntArray | None = None, *, sensing: bool = True
    ) -> Readings:
        """m = F^k + n, n ~ N(0, V) (eq 3), for sensors at positions q (rows) with these ids.

        With `sensing` off (the quiet ticks at the end of a mission) nobody observes anything.
        """
        s = self.scenario.sensors
        row, cell, dist_sq = self.observed(q if sensing else q[:0])
        sensor = row if ids is None else np.asarray(ids, dtype=np.int64)[row]
        variance = measurement_variance(dist_sq, s.sensing_range, s.c_v)
        noise = normal(self.scenario.seed, Stream.NOISE, tick, sensor, cell)
        value = self.truth[cell] + np.sqrt(variance) * noise
        return Readings(sensor, cell, value, variance)
