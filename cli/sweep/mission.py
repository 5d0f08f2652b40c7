"""One mission of a sweep: the reference simulation through its public entry point, measured.

`run_mission` never raises for the mission's sake: whatever the reference (or a user filter
in it) raises becomes an Outcome with its error, so a sweep goes on past a failed mission.
An Outcome holds plain floats only, and JSON keeps every one to the bit (Python writes the
shortest repr that reads back to the same double), so a journal line, a pickle from a worker
and a Dask result all carry the same numbers.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

from coopsense.broker_sim.reference import ReferenceResult, run_reference
from coopsense.cli.mission.paper import mission_metrics
from coopsense.cli.sweep.grid import Mission

# a map's measures: (the table's column, the key of cli.reports.summary.map_stats)
MAP_MEASURES = (
    ("rmse", "rmse_mean"),
    ("rmse_worst", "rmse_worst"),
    ("rmse_ratio", "rmse_ratio_mean"),
    ("rmse_ratio_worst", "rmse_ratio_worst"),
    ("disagreement", "disagreement"),
)
# the flock's measures, one per mission: (the table's column, the key of mission_metrics' swarm)
FLOCK_MEASURES = (
    ("min_distance", "min_inter_sensor_distance"),
    ("largest_component", "min_largest_component_fraction"),
)


@dataclass(frozen=True)
class Outcome:
    """What one mission gave: per map (in the reference's order, the centre's last) its
    measures (MAP_MEASURES' columns), the flock's (FLOCK_MEASURES'), the wall seconds it took
    where it ran, and its error (None: it finished)."""

    mission: int
    seconds: float
    maps: dict[str, dict[str, float | None]] = field(default_factory=dict)
    flock: dict[str, float | None] = field(default_factory=dict)
    error: str | None = None

    def as_json(self) -> dict[str, Any]:
        return {
            "mission": self.mission,
            "seconds": self.seconds,
            "maps": self.maps,
            "flock": self.flock,
            "error": self.error,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Outcome:
        return cls(
            mission=int(data["mission"]),
            seconds=float(data["seconds"]),
            maps={str(k): dict(v) for k, v in data["maps"].items()},
            flock=dict(data["flock"]),
            error=data["error"],
        )


def run_mission(mission: Mission) -> Outcome:
    """Run `mission` in the reference (`run_reference`, its public entry point) and measure it."""
    start = time.perf_counter()
    try:
        result = run_reference(
            mission.scenario, with_loss=mission.with_loss, filters=mission.filters
        )
        return measure(mission, result, time.perf_counter() - start)
    except (Exception, SystemExit) as err:  # noqa: BLE001 - a failed mission is a row, not a crash
        return failed(mission, time.perf_counter() - start, said(err))


def measure(mission: Mission, result: ReferenceResult, seconds: float) -> Outcome:
    """The Outcome of `mission`, whose reference run gave `result` in `seconds`."""
    measured = mission_metrics(result)
    maps = {
        name: {column: stats[key] for column, key in MAP_MEASURES}
        for name, stats in measured["variants"].items()
    }
    flock = {column: measured["swarm"][key] for column, key in FLOCK_MEASURES}
    return Outcome(mission.index, seconds, maps, flock)


def failed(mission: Mission, seconds: float, error: str) -> Outcome:
    return Outcome(mission.index, seconds, error=error)


def said(err: BaseException) -> str:
    """An exception on one line: its type and its message."""
    text = " ".join(str(err).split())
    return f"{type(err).__name__}: {text}" if text else type(err).__name__
