"""Summaries shared by `coopsense reproduce` and `coopsense run`: map statistics, tables, JSON."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rich import box
from rich.console import Console
from rich.table import Table

from coopsense.broker_sim import metrics

FloatArray = NDArray[np.float64]
CENTRALIZED = "centralized"


def none_if_not_finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def ratio(x: float, bar: float) -> float | None:
    return none_if_not_finite(x / bar) if bar > 0 else None


def map_stats(
    estimate: FloatArray, truth: FloatArray, observed: NDArray[np.bool_], bar: tuple[float, float]
) -> dict[str, float | None]:
    """Map RMSE and max error (per-sensor mean and worst, and their ratios to `bar`)."""
    rmse = np.atleast_1d(metrics.map_rmse(estimate, truth, observed))
    err = np.atleast_1d(metrics.max_error(estimate, truth, observed))
    est = np.atleast_2d(estimate)
    known = (~np.isnan(est[:, observed])).mean(axis=1) if observed.any() else np.ones(len(est))
    stats = {
        "rmse_mean": float(rmse.mean()),
        "rmse_worst": float(rmse.max()),
        "rmse_ratio_mean": ratio(float(rmse.mean()), bar[0]),
        "rmse_ratio_worst": ratio(float(rmse.max()), bar[0]),
        "max_error_mean": float(err.mean()),
        "max_error_worst": float(err.max()),
        "max_error_ratio_mean": ratio(float(err.mean()), bar[1]),
        "max_error_ratio_worst": ratio(float(err.max()), bar[1]),
        # A sensor's unknown cells count as estimate 0 in the RMSE (broker_sim.metrics), so
        # the share of cells it knows explains much of a filter's error.
        "known_cells_min": float(known.min()),
        "disagreement": metrics.disagreement(est, observed) if len(est) > 1 else 0.0,
    }
    return {k: none_if_not_finite(v) if v is not None else None for k, v in stats.items()}


def fmt(x: object) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, float):
        return f"{x:.4g}"
    return str(x)


# (label, metrics key, shown in the terminal): the terminal leaves out the mean max error to
# fit 80 columns; summary.md and metrics.json have everything.
VARIANT_COLUMNS = (
    ("RMSE mean", "rmse_mean", True),
    ("RMSE worst", "rmse_worst", True),
    ("RMSE/C mean", "rmse_ratio_mean", True),
    ("RMSE/C worst", "rmse_ratio_worst", True),
    ("max err mean", "max_error_mean", False),
    ("max err worst", "max_error_worst", True),
    ("max err/C mean", "max_error_ratio_mean", False),
    ("max err/C worst", "max_error_ratio_worst", True),
    ("known cells", "known_cells_min", True),
)


def variant_rows(variants: Mapping[str, Mapping[str, Any]]) -> list[list[str]]:
    """One row of text per variant, in VARIANT_COLUMNS order."""
    return [
        [name, *(fmt(stats[key]) for _, key, _ in VARIANT_COLUMNS)]
        for name, stats in variants.items()
    ]


def variants_table(variants: Mapping[str, Mapping[str, Any]], title: str) -> Table:
    """The terminal's variant table (the columns marked for the terminal)."""
    shown = [k for k, (_, _, terminal) in enumerate(VARIANT_COLUMNS) if terminal]
    table = Table(title=title, box=box.SIMPLE_HEAD, padding=(0, 0), pad_edge=False)
    table.add_column("variant", no_wrap=True, min_width=max(map(len, variants)))
    for k in shown:
        # Two-line headers keep the columns as narrow as their numbers.
        table.add_column("\n".join(VARIANT_COLUMNS[k][0].rsplit(" ", 1)), justify="right")
    for row in variant_rows(variants):
        table.add_row(row[0], *(row[k + 1] for k in shown))
    return table


def pairs_table(rows: list[list[str]], title: str) -> Table:
    table = Table(title=title, box=box.SIMPLE_HEAD)
    table.add_column("metric")
    table.add_column("value", justify="right")
    for row in rows:
        table.add_row(*row)
    return table


def md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def json_safe(x: Any) -> Any:
    """Plain JSON values: numpy scalars become Python numbers, NaN and inf become null."""
    if isinstance(x, Mapping):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


__all__ = ["CENTRALIZED", "Console", "json_safe", "map_stats", "md_table", "variants_table"]
