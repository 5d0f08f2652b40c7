"""The flock table: does the flock hold for any n? (2-D and 3-D, reference simulation.)

`scaled_scenario(n, dims)` is the paper's mission grown for n sensors: the area's side scales by
sqrt(n / 20) around the paper's centre (the paper's density of sensors per area), the grid keeps
the paper's cell size and the path the paper's line spacing; the field's Gaussians move with the
area; the start square keeps the paper's placement relative to the leader's first point (its
centre half a unit along x and a tenth along y off it), so a big flock does not start many units
from the leader. For n = 20 it is the paper scenario, field for field (only the name differs).

`run_row(scenario, ticks)` runs it with no map filter (the fusion centre still records which
cells were observed) and returns a FlockRow of the targets:

- min distance / d over every recorded tick (target >= 0.3, d the lattice distance);
- the smallest largest-component share from tick 10 on (target 1: one component, range r);
- coverage: the share of cells observed among those the path has swept so far, i.e. within
  line_spacing / 2 of the leader's path up to the last tick (all cells for a whole mission;
  target 1, 2-D only: a 3-D flock at height 0 observes the same cells);
- the max (and mean) tracking error ||mean(q) - q_t|| after tick 100, as `coopsense run`
  reports it (`max_tracking_error_after_100_ticks`; target <= 0.5, the paper's mission 0.33).

The rules that make the defaults hold for any n are in `agents/flocking.py` (the tracking gains
scale by beta = min(1, 20 / n), c_2^alpha is capped at the step's stability bound),
`agents/coverage.py` (the leader slows by sqrt(beta)) and `broker_sim/dynamics.py` (a start
square of more than 5 to a row is spread to d). `short_ticks` shortens a mission to its first
passes, turns included. `coopsense bench flock [--short]` prints the table.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from coopsense.agents.coverage import CoveragePath, mission_ticks
from coopsense.broker_sim.dynamics import start_offsets
from coopsense.broker_sim.field import cell_centres
from coopsense.broker_sim.reference import run_reference
from coopsense.protocol.scenario import Scenario

PAPER_N = 20
TABLE_N = (10, 20, 40, 100, 200)
CONNECTED_FROM_TICK = 10
TRACKING_SETTLE_TICKS = 100
# the targets
MIN_DISTANCE_OVER_D = 0.3
MAX_TRACKING_ERROR = 0.5


def area_scale(n: int) -> float:
    """The side's factor sqrt(n / 20): the paper's sensors per unit area."""
    return math.sqrt(n / PAPER_N)


def scaled_scenario(n: int, dims: int = 2, *, cells_per_axis: int | None = None) -> Scenario:
    """The paper scenario for n sensors in `dims` dimensions (see the module docstring);
    `cells_per_axis` instead of the paper's cell size, for a grid of that many cells a side."""
    paper = Scenario()
    g = paper.grid
    s = area_scale(n)
    cx, cy = (g.x_min + g.x_max) / 2.0, (g.y_min + g.y_max) / 2.0
    hx, hy = s * (g.x_max - g.x_min) / 2.0, s * (g.y_max - g.y_min) / 2.0
    cell_x, cell_y = g.spacing
    comps = [
        {
            "weight": c.weight,
            "mean": (cx + s * (c.mean[0] - cx), cy + s * (c.mean[1] - cy)),
            "cov": c.cov,
        }
        for c in paper.field.components
    ]
    data: dict[str, object] = {
        "name": "paper" if (n, dims) == (PAPER_N, 2) else f"flock-{n}-{dims}d",
        "grid": {
            "x_min": cx - hx,
            "x_max": cx + hx,
            "y_min": cy - hy,
            "y_max": cy + hy,
            "cells_x": cells_per_axis or max(2, round(2.0 * hx / cell_x) + 1),
            "cells_y": cells_per_axis or max(2, round(2.0 * hy / cell_y) + 1),
        },
        "field": {"components": comps},
        "sensors": {"count": n, "dims": dims},
    }
    draft = Scenario.model_validate(data)
    # the start square's centre keeps the paper's offset from the leader's first point
    offset = _start_centre(paper) - CoveragePath(paper).waypoints[0]
    corner = CoveragePath(draft).waypoints[0] + offset - (_start_centre(draft) - (cx - hx, cy - hy))
    sensors = dict(draft.sensors.model_dump(), start_corner=tuple(round(c, 9) for c in corner))
    return Scenario.model_validate(dict(data, sensors=sensors))


def _start_centre(scenario: Scenario) -> np.ndarray:
    """Centre of the (unjittered) start square when its corner is the area's lower-left."""
    g = scenario.grid
    offsets = start_offsets(scenario)
    return np.array([(g.x_min + offsets[:, 0]).mean(), (g.y_min + offsets[:, 1]).mean()])


def short_ticks(scenario: Scenario, turns: int = 2, after: int = 100) -> int:
    """Ticks of the mission's first passes: until the leader has made `turns` turns (reached
    the start of line turns + 1), plus `after` ticks; never more than the whole mission."""
    path = CoveragePath(scenario)
    k = min(2 * turns, len(path.arc) - 1)
    reach = math.ceil(float(path.arc[k]) / (path.speed * path.dt))
    return min(reach + after, mission_ticks(scenario))


@dataclass(frozen=True)
class FlockRow:
    """One row of the table (see the module docstring for each figure)."""

    n: int
    dims: int
    ticks: int
    min_distance_over_d: float
    min_largest_component: float
    coverage: float
    max_tracking_error: float
    mean_tracking_error: float

    @property
    def failures(self) -> list[str]:
        """The targets this row misses (empty: it holds)."""
        out = []
        if not self.min_distance_over_d >= MIN_DISTANCE_OVER_D:
            out.append(f"min distance {self.min_distance_over_d:.3f} d < {MIN_DISTANCE_OVER_D} d")
        if self.min_largest_component < 1.0:
            out.append(f"largest component fell to {self.min_largest_component:.3f}")
        if self.dims == 2 and self.coverage < 1.0:
            out.append(f"coverage {self.coverage:.4f} < 1")
        if not self.max_tracking_error <= MAX_TRACKING_ERROR:
            out.append(f"tracking error {self.max_tracking_error:.3f} > {MAX_TRACKING_ERROR}")
        return out


def swept_cells(scenario: Scenario, ticks: int) -> np.ndarray:
    """Cells within line_spacing / 2 of the leader's path over the first `ticks` ticks."""
    path = CoveragePath(scenario)
    travelled = min(ticks * path.dt * path.speed, path.length)
    k = int(np.searchsorted(path.arc, travelled, side="right"))
    points = np.vstack([path.waypoints[:k], path.leader(ticks)[0][:2]])
    centres = cell_centres(scenario.grid)
    near = np.full(len(centres), np.inf)
    for k in range(len(points) - 1):
        a, b = points[k], points[k + 1]
        ab = b - a
        t = np.clip((centres - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        near = np.minimum(near, np.linalg.norm(centres - (a + t[:, None] * ab), axis=1))
    return np.asarray(near <= scenario.coverage.line_spacing / 2.0 + 1e-9)


def run_row(scenario: Scenario, ticks: int | None = None) -> FlockRow:
    """Run `scenario` (its first `ticks` ticks, or all of it) and measure the targets."""
    result = run_reference(scenario, filters=[], ticks=ticks)
    rec = result.metrics
    tick = np.asarray(rec.tick)
    settled = np.asarray(rec.tracking_error)[tick >= TRACKING_SETTLE_TICKS]
    comp = np.asarray(rec.largest_component)[tick >= CONNECTED_FROM_TICK]
    swept = swept_cells(scenario, result.ticks)
    return FlockRow(
        n=scenario.sensors.count,
        dims=scenario.sensors.dims,
        ticks=result.ticks,
        min_distance_over_d=min(rec.min_distance) / scenario.lattice_distance,
        min_largest_component=float(comp.min()),
        coverage=float(result.observed[swept].mean()),
        max_tracking_error=float(settled.max()) if len(settled) else math.nan,
        mean_tracking_error=float(settled.mean()) if len(settled) else math.nan,
    )


def flock_table(
    ns: tuple[int, ...] = TABLE_N, dims: tuple[int, ...] = (2, 3), *, short: bool = False
) -> Iterator[FlockRow]:
    """The table: one row per (n, dims), whole missions or (`short`) their first passes,
    each row run when the caller asks for it (so the caller may time it)."""
    for m in dims:
        for n in ns:
            sc = scaled_scenario(n, m)
            yield run_row(sc, short_ticks(sc) if short else None)
