"""The figures of `coopsense sweep`: each map's RMSE over the centre's, with its 95% interval
over the seeds, against each swept parameter.

One figure per parameter that takes two values or more (`sweep_<field>.png`): the parameter
along x, a line per map, one panel per combination of the other swept parameters' values.
A sweep of seeds alone draws one figure (`sweep_maps.png`), a point per map. Like the other
figures (`cli.reports.figures`), built on a matplotlib Figure, rendered with Agg.
"""

from __future__ import annotations

import itertools
import json
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from coopsense.cli.reports.figures import DPI
from coopsense.cli.reports.summary import CENTRALIZED
from coopsense.cli.sweep.grid import JsonValue, Plan, shown
from coopsense.cli.sweep.table import Summary

DRAWN = "rmse_ratio"
PANEL_SIZE = (5.0, 3.6)  # inches per panel


def figure_name(field: str) -> str:
    return "sweep_" + re.sub(r"[^A-Za-z0-9]+", "_", field).strip("_") + ".png"


def sweep_figures(out: Path, plan: Plan, summaries: Sequence[Summary]) -> list[Path]:
    """Every figure of the sweep into `out`; the paths written."""
    drawn = [s for s in summaries if s.measure == DRAWN and s.map != CENTRALIZED]
    if not drawn:
        return []
    seeds = max(s.interval.n for s in drawn)
    # each field's values as the validated scenarios have them, in the plan's order
    values = {f: _values(drawn, f) for f in plan.fields}
    swept = [f for f in plan.fields if len(values[f]) > 1]
    if not swept:
        path = out / "sweep_maps.png"
        _maps_figure(path, drawn, seeds)
        return [path]
    written = []
    for field in swept:
        path = out / figure_name(field)
        others = {f: values[f] for f in swept if f != field}
        _parameter_figure(path, field, values[field], others, drawn, seeds)
        written.append(path)
    return written


def _parameter_figure(
    path: Path,
    field: str,
    values: list[JsonValue],
    others: dict[str, list[JsonValue]],
    drawn: Sequence[Summary],
    seeds: int,
) -> None:
    panels = list(itertools.product(*others.values()))
    cols = min(3, len(panels))
    rows = math.ceil(len(panels) / cols)
    fig = Figure(figsize=(PANEL_SIZE[0] * cols, PANEL_SIZE[1] * rows + 0.6), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False, sharey=True)  # one scale: panels compare
    for p, panel in enumerate(panels):
        ax = axes[p // cols][p % cols]
        wanted = dict(zip(others, panel, strict=True))
        here = [s for s in drawn if all(_same(_param(s, f), v) for f, v in wanted.items())]
        _lines(ax, here, field, values)
        ax.set_title(", ".join(f"{f}={shown(v)}" for f, v in wanted.items()), fontsize=9)
    for p in range(len(panels), rows * cols):
        axes[p // cols][p % cols].set_visible(False)
    # one legend for every panel (the maps are the same in each), beside them
    fig.legend(*axes[0][0].get_legend_handles_labels(), loc="outside right upper", fontsize=8)
    fig.suptitle(
        f"RMSE over the centre's against {field}: mean and 95% interval over {seeds} seeds"
    )
    fig.savefig(path, dpi=DPI)


def _lines(ax: Any, here: Sequence[Summary], field: str, values: list[JsonValue]) -> None:
    """A line per map: its mean and interval at each value of `field`."""
    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
    names = list(dict.fromkeys(s.map for s in here))
    span = (max(values) - min(values)) if numeric else len(values)
    for m, name in enumerate(names):
        dodge = 0.012 * span * (m - (len(names) - 1) / 2)
        points = [s for s in here if s.map == name]
        xs, ys, below, above = [], [], [], []
        for s in points:
            x, mean = _param(s, field), s.interval.mean
            if mean is None:
                continue
            xs.append((x if numeric else _index(values, x)) + dodge)
            ys.append(mean)
            below.append(mean - s.interval.low if s.interval.low is not None else 0.0)
            above.append(s.interval.high - mean if s.interval.high is not None else 0.0)
        ax.errorbar(xs, ys, yerr=[below, above], marker="o", ms=4, capsize=3, label=name)
    if not numeric:
        ax.set_xticks(range(len(values)), [shown(v) for v in values])
    _finish(ax, field)


def _maps_figure(path: Path, drawn: Sequence[Summary], seeds: int) -> None:
    fig = Figure(figsize=(max(6.0, 1.1 * len(drawn)), 4.2), layout="constrained")
    ax = fig.subplots()
    for x, s in enumerate(drawn):
        mean = s.interval.mean if s.interval.mean is not None else math.nan
        low = mean - s.interval.low if s.interval.low is not None else 0.0
        high = s.interval.high - mean if s.interval.high is not None else 0.0
        ax.errorbar([x], [mean], yerr=[[low], [high]], marker="o", capsize=4, label=s.map)
    ax.set_xticks(range(len(drawn)), [s.map for s in drawn], rotation=30, ha="right")
    _finish(ax, "map")
    fig.suptitle(f"RMSE over the centre's: mean and 95% interval over {seeds} seeds")
    fig.savefig(path, dpi=DPI)


def _finish(ax: Any, xlabel: str) -> None:
    ax.axhline(1.0, color="0.4", lw=0.8, ls="--", label="the centre's")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("RMSE / the centre's RMSE")
    ax.grid(alpha=0.3)


def _param(s: Summary, field: str) -> JsonValue:
    return dict(s.params)[field]


def _key(value: JsonValue) -> str:
    return json.dumps(value, sort_keys=True)


def _same(a: JsonValue, b: JsonValue) -> bool:
    return _key(a) == _key(b)


def _index(values: list[JsonValue], value: JsonValue) -> int:
    return [_key(v) for v in values].index(_key(value))


def _values(drawn: Sequence[Summary], field: str) -> list[JsonValue]:
    """The values `field` takes in the summaries, in their order, each once."""
    return list({_key(v): v for v in (_param(s, field) for s in drawn)}.values())
