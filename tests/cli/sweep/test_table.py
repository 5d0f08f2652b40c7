"""The tidy and summary tables: the plan's order, floats to the bit, failures as rows."""

from __future__ import annotations

import csv
import io
import math
import random

from coopsense.cli.sweep.grid import plan_missions
from coopsense.cli.sweep.mission import Outcome
from coopsense.cli.sweep.table import (
    FLOCK,
    csv_text,
    summaries,
    summary_columns,
    summary_rows,
    tidy_columns,
    tidy_rows,
)
from tests.cli.sweep.conftest import tiny_plan

PLAN = tiny_plan("radio.loss=0,0.2", seeds=3)
MISSIONS = plan_missions(PLAN)


def made_up(k: int) -> Outcome:
    """An outcome with awkward floats: thirds, tiny and huge ones."""
    value = (k + 1) / 3.0
    maps: dict[str, dict[str, float | None]] = {
        "stream": {"rmse": value, "rmse_ratio": 1 + 1e-17 * k + value * 1e-9, "disagreement": None},
        "centralized": {"rmse": value * 1e300, "rmse_ratio": 1.0, "disagreement": 0.0},
    }
    return Outcome(k, 0.5 + k, maps, {"min_distance": 0.1 / (k + 7), "largest_component": 1.0})


def parsed(text: str) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(text)))


def test_rows_follow_the_plan_whatever_order_missions_finished_in() -> None:
    outcomes = {m.index: made_up(m.index) for m in MISSIONS}
    shuffled = list(outcomes.items())
    random.Random(1).shuffle(shuffled)
    assert tidy_rows(MISSIONS, dict(shuffled)) == tidy_rows(MISSIONS, outcomes)
    rows = tidy_rows(MISSIONS, outcomes)
    assert [(r["mission"], r["map"]) for r in rows] == [
        (k, name) for k in range(6) for name in ("stream", "centralized")
    ]
    assert rows[4]["radio.loss"] == 0.0
    assert rows[6]["radio.loss"] == 0.2
    assert [r["seed"] for r in rows[::2]] == [0, 1, 2, 0, 1, 2]


def test_every_float_reads_back_to_the_same_double() -> None:
    outcomes = {m.index: made_up(m.index) for m in MISSIONS}
    text = csv_text(tidy_columns(PLAN), tidy_rows(MISSIONS, outcomes))
    for row, read in zip(tidy_rows(MISSIONS, outcomes), parsed(text), strict=True):
        for column in ("rmse", "rmse_ratio", "min_distance", "seconds"):
            assert float(read[column]) == row[column]
        assert read["disagreement"] == ("" if row["disagreement"] is None else "0.0")
    assert list(parsed(text)[0]) == tidy_columns(PLAN)


def test_a_failed_mission_is_one_row_with_its_error_and_unfinished_ones_none() -> None:
    outcomes = {0: made_up(0), 2: Outcome(2, 1.0, error="SystemExit: 3")}
    rows = parsed(csv_text(tidy_columns(PLAN), tidy_rows(MISSIONS, outcomes)))
    assert [(r["mission"], r["map"], r["error"]) for r in rows] == [
        ("0", "stream", ""),
        ("0", "centralized", ""),
        ("2", "", "SystemExit: 3"),
    ]


def test_the_summary_is_the_mean_and_interval_over_a_points_seeds() -> None:
    outcomes = {m.index: made_up(m.index) for m in MISSIONS}
    outcomes[4] = Outcome(4, 1.0, error="boom")
    rows = summaries(MISSIONS, outcomes)
    first = next(s for s in rows if s.point == 0 and s.map == "stream" and s.measure == "rmse")
    assert first.interval.n == 3
    assert first.interval.mean == (1 / 3 + 2 / 3 + 3 / 3) / 3
    assert first.interval.low is not None
    assert first.interval.high is not None
    assert first.interval.low < first.interval.mean < first.interval.high
    assert first.failed == 0
    second = next(s for s in rows if s.point == 1 and s.map == "stream" and s.measure == "rmse")
    assert second.interval.n == 2  # mission 4 failed
    assert second.failed == 1
    assert second.interval.mean == (4 / 3 + 6 / 3) / 2
    none = next(s for s in rows if s.map == "stream" and s.measure == "disagreement")
    assert none.interval.n == 0
    assert none.interval.mean is None
    flock = [s for s in rows if s.map == FLOCK and s.point == 0]
    assert [s.measure for s in flock] == ["min_distance", "largest_component"]
    assert flock[0].interval.mean == math.fsum(0.1 / (k + 7) for k in range(3)) / 3
    table = parsed(csv_text(summary_columns(PLAN), summary_rows(rows)))
    assert table[0] == {
        "radio.loss": "0.0",
        "map": "stream",
        "measure": "rmse",
        "n": "3",
        "mean": repr(first.interval.mean),
        "ci95_low": repr(first.interval.low),
        "ci95_high": repr(first.interval.high),
        "failed": "0",
    }
