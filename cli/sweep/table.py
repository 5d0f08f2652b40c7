"""A sweep's tables, as rows: the tidy table (a row per mission and map) and the summary (a
mean and a 95% interval per grid point, map and measure).

Sans-IO: missions and outcomes in, rows and CSV text out. Rows are in the plan's order
(mission, then map in the reference's order), whatever order the missions finished in, and
every float is written as Python's repr, the shortest text that reads back to the same
double: the same seeded sweep gives the same table to the bit wherever it ran, but for the
`seconds` column (wall time where each mission ran).
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from coopsense.cli.sweep.grid import JsonValue, Mission, Plan
from coopsense.cli.sweep.mission import FLOCK_MEASURES, MAP_MEASURES, Outcome
from coopsense.cli.sweep.stats import Interval, mean_interval

FLOCK = "(flock)"  # the summary's rows of the flock's measures, which are per mission
SECONDS = "seconds"  # the one column that differs between two runs of one sweep
MAP_COLUMNS = tuple(column for column, _ in MAP_MEASURES)
FLOCK_COLUMNS = tuple(column for column, _ in FLOCK_MEASURES)
# the summary's measures of each map (the ratio to the centre's is what the figures draw)
SUMMARISED = ("rmse", "rmse_ratio", "disagreement")

Row = dict[str, JsonValue]


def tidy_columns(plan: Plan) -> list[str]:
    return ["mission", *plan.fields, "seed", "map", *MAP_COLUMNS, *FLOCK_COLUMNS, SECONDS, "error"]


def tidy_rows(missions: Sequence[Mission], outcomes: Mapping[int, Outcome]) -> list[Row]:
    """A row per finished mission and map (one row, with its error, for a failed mission),
    in the plan's order."""
    rows: list[Row] = []
    for mission in missions:
        outcome = outcomes.get(mission.index)
        if outcome is None:
            continue
        head: Row = {"mission": mission.index, **dict(mission.params), "seed": mission.seed}
        tail: Row = {**outcome.flock, SECONDS: outcome.seconds, "error": outcome.error}
        if outcome.error is not None:
            rows.append({**head, "map": None, **tail})
        rows += [
            {**head, "map": name, **measures, **tail} for name, measures in outcome.maps.items()
        ]
    return rows


@dataclass(frozen=True)
class Summary:
    """One grid point's mean and interval of one measure of one map, over its seeds."""

    point: int
    params: tuple[tuple[str, JsonValue], ...]
    map: str
    measure: str
    interval: Interval
    failed: int  # the point's missions that failed


def summaries(missions: Sequence[Mission], outcomes: Mapping[int, Outcome]) -> list[Summary]:
    """Per grid point (in the plan's order), per map (the reference's order) and measure: the
    mean over the point's finished seeds, with its interval; then the flock's measures."""
    by_point: dict[int, list[Mission]] = {}
    for mission in missions:
        by_point.setdefault(mission.point, []).append(mission)
    rows: list[Summary] = []
    for point, group in by_point.items():
        done = [outcomes[m.index] for m in group if m.index in outcomes]
        ok = [o for o in done if o.error is None]
        failed = len(done) - len(ok)
        params = group[0].params
        names = list(dict.fromkeys(name for o in ok for name in o.maps))
        for name in names:
            for measure in SUMMARISED:
                values = [o.maps[name][measure] for o in ok if name in o.maps]
                rows.append(Summary(point, params, name, measure, mean_interval(values), failed))
        for measure in FLOCK_COLUMNS if ok else ():
            values = [o.flock[measure] for o in ok]
            rows.append(Summary(point, params, FLOCK, measure, mean_interval(values), failed))
    return rows


def summary_columns(plan: Plan) -> list[str]:
    return [*plan.fields, "map", "measure", "n", "mean", "ci95_low", "ci95_high", "failed"]


def summary_rows(rows: Iterable[Summary]) -> list[Row]:
    return [
        {
            **dict(s.params),
            "map": s.map,
            "measure": s.measure,
            "n": s.interval.n,
            "mean": s.interval.mean,
            "ci95_low": s.interval.low,
            "ci95_high": s.interval.high,
            "failed": s.failed,
        }
        for s in rows
    ]


def cell(value: JsonValue) -> str:
    """A value as CSV text: floats as their repr (to the bit), None empty, others as JSON."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int | str):
        return str(value)
    return json.dumps(value, sort_keys=True)


def csv_text(columns: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> str:
    """The rows as CSV (a header line, then a line per row; a missing value is empty)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([cell(row.get(column)) for column in columns])
    return out.getvalue()
