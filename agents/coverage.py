"""The virtual leader's boustrophedon coverage path (DESIGN.md §2.5; the paper's section 4.2).

The leader (q_t, p_t) sweeps along x, steps along y by the line spacing, and sweeps back, at
constant speed, inset from the area's edge by the margin; after the last line it holds still for
the settle ticks. Every sensor computes (q_t, p_t) from the scenario and the tick, so no leader
message is ever sent.

The leader's speed is `coverage.speed` * sqrt(beta(n)), beta(n) = min(1, 20 / n) the tracking
gains' factor (`agents/flocking.py`, rule 1): the path's corners are steps in p_t, and the
flock's centroid answers a step dv like e'' = -k e - c e' with k = beta (c_1^t + c_1^mc), whose
peak error is dv * 0.237 / sqrt(beta) for the paper's gains (0.336 at the paper's 90 degree
corners, dv = sqrt(2), where the paper's mission measures 0.33). Slowing by sqrt(beta) keeps
that peak at the paper's for any n. At n <= 20 the speed is exactly `coverage.speed`.
"""

from __future__ import annotations

import bisect
import math
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.flocking import tracking_scale
from coopsense.protocol.scenario import Scenario

FloatArray = NDArray[np.float64]


class CoveragePath:
    """Waypoints of the lawn-mower path and the leader's state at any tick."""

    def __init__(self, scenario: Scenario) -> None:
        g, c = scenario.grid, scenario.coverage
        self.dims = scenario.sensors.dims
        self.dt = scenario.dt
        beta = tracking_scale(scenario.sensors.count)
        self.speed = c.speed if beta >= 1.0 else c.speed * math.sqrt(beta)
        self.settle_ticks = c.settle_ticks
        margin = c.line_spacing / 2.0 if c.margin is None else c.margin
        x0, x1 = g.x_min + margin, g.x_max - margin
        y0, y1 = g.y_min + margin, max(g.y_max - margin, g.y_min + margin)
        n_lines = max(1, math.ceil((y1 - y0) / c.line_spacing - 1e-9) + 1)
        ys = np.linspace(y0, y1, n_lines) if n_lines > 1 else np.array([y0])
        points = []
        for k, y in enumerate(ys):
            a, b = (x0, x1) if k % 2 == 0 else (x1, x0)
            points += [(a, y), (b, y)]
        self.waypoints = np.asarray(points, dtype=np.float64)
        seg = np.diff(self.waypoints, axis=0)
        self.seg_len = np.hypot(seg[:, 0], seg[:, 1])
        self.seg_dir = seg / np.where(self.seg_len > 0, self.seg_len, 1.0)[:, None]
        self.arc = np.r_[0.0, np.cumsum(self.seg_len)]
        self._arc = self.arc.tolist()  # for bisect: a leader is asked for every tick

    @cached_property
    def length(self) -> float:
        return float(self.arc[-1])

    @cached_property
    def travel_ticks(self) -> int:
        return math.ceil(self.length / (self.speed * self.dt))

    @property
    def mission_ticks(self) -> int:
        """The whole path plus the settle ticks."""
        return self.travel_ticks + self.settle_ticks

    def _travelled(self, tick: int) -> float:
        """The arc length the leader has covered by the start of `tick`."""
        return min(tick * self.dt * self.speed, self.length)

    def leader(self, tick: int) -> tuple[FloatArray, FloatArray]:
        """(q_t, p_t) at the start of a tick, in the scenario's dimension (height 0 in 3-D)."""
        s = self._travelled(tick)
        # np.searchsorted(arc, s, side="right") - 1, clipped to a segment: bisect on a list
        k = min(max(bisect.bisect_right(self._arc, s) - 1, 0), len(self.seg_len) - 1)
        q2 = self.waypoints[k] + (s - self.arc[k]) * self.seg_dir[k]
        p2 = self.speed * self.seg_dir[k] if s < self.length else np.zeros(2)
        q, p = np.zeros(self.dims), np.zeros(self.dims)
        q[:2], p[:2] = q2, p2
        return q, p

    def trail(self, tick: int) -> FloatArray:
        """The path the leader has travelled by the start of `tick`: the waypoints it has
        passed (not the one it is at), then q_t, one row each (2-D; the leader moves straight
        between waypoints)."""
        passed = bisect.bisect_left(self._arc, self._travelled(tick))
        here = self.leader(tick)[0][:2]
        return np.vstack([self.waypoints[:passed], here[None, :]])


def mission_ticks(scenario: Scenario) -> int:
    """The scenario's tick count, or the path's when the scenario leaves it open."""
    return CoveragePath(scenario).mission_ticks if scenario.ticks is None else scenario.ticks
