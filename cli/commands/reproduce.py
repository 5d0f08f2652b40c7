"""`coopsense reproduce`: the paper's section 5 (figures 4-9) from the reference simulation.

What is drawn, and from which filter:
- fig 4: ten sensors around one cell (the cell where the field peaks), placed from the seed,
  running CF1 under weight design 1 and design 2, and the ratio filter, on their readings.
  (`broker_sim.consensus_demo`)
- figs 5-9: one reference mission with every filter (`cli.mission.paper`), drawn by
  `cli.reports.paper`.
With `--seeds N` the mission (and fig 4) also runs on the next N - 1 seeds, in worker
processes (`cli.sweep.paper_seeds`), and every claim of `summary.md` gets its 95% interval over
the N seeds and says whether they settle it.
Everything lands in one folder: the PNGs, `metrics.json` and `summary.md`.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from coopsense.broker_sim.consensus_demo import consensus_demo, demo_metrics
from coopsense.cli.commands.common import Filters, fail, output_folder, scenario_from
from coopsense.cli.mission.paper import (
    NORMAL_VARIANT,
    PAPER_VARIANT,
    SHOWN_SENSOR,
    mission_metrics,
    run_mission,
)
from coopsense.cli.reports.paper import print_summary, summary_markdown, write_figures
from coopsense.cli.reports.progress import ProgressBar
from coopsense.cli.reports.summary import (
    json_safe,
)
from coopsense.cli.sweep.grid import Plan, SweepError
from coopsense.cli.sweep.local import cores
from coopsense.cli.sweep.paper_seeds import seeded_claims, seeds_plan
from coopsense.protocol.scenario import Scenario

DEFAULT_OUT = Path("out/reproduce")


# --------------------------------------------------------------------------- the mission


def reproduce_paper(
    scenario: Scenario,
    out: Path,
    *,
    quiet: bool = False,
    seeds: Plan | None = None,
    workers: int = 1,
) -> dict[str, Any]:
    """Run everything, write the figures, metrics.json and summary.md; return the metrics.
    With `seeds` (`seeds_plan`), the claims over its seeds too, on `workers` processes."""
    start = time.perf_counter()
    demo = consensus_demo(scenario)
    demo_seconds = time.perf_counter() - start
    with ProgressBar("reference run", quiet=quiet) as bar:
        result, snapshots, mission_seconds = run_mission(scenario, bar)
    claims = None
    if seeds is not None:
        seeds_start = time.perf_counter()
        with ProgressBar("seeds", quiet=quiet) as bar:
            claims = seeded_claims(seeds, (result, mission_seconds, demo), workers, bar)
        claims["wall_time_s"] = time.perf_counter() - seeds_start
    out.mkdir(parents=True, exist_ok=True)
    fig_start = time.perf_counter()
    written = write_figures(out, result, snapshots, demo)
    fig_seconds = time.perf_counter() - fig_start
    report: dict[str, Any] = {
        "scenario": {
            "name": scenario.name,
            "seed": scenario.seed,
            "sensors": scenario.sensors.count,
            "cells": scenario.grid.n_cells,
            "ticks": result.ticks,
            "iterations_per_tick": scenario.consensus.iterations,
            "default_variant": scenario.consensus.default_variant,
        },
        "shown_sensor": SHOWN_SENSOR,
        "paper_variant": PAPER_VARIANT,
        "normal_variant": NORMAL_VARIANT,
        **mission_metrics(result),
        "fig4": demo_metrics(demo),
        "wall_time_s": {
            "reference_run": mission_seconds,
            "fig4_consensus": demo_seconds,
            "figures": fig_seconds,
            "total": time.perf_counter() - start,
        },
        "figures": [p.name for p in written],
        "out": str(out),
    }
    if claims is not None:
        report["claims"] = claims
    report = dict(json_safe(report))
    # allow_nan=False: a NaN that slipped past _json_safe fails here rather than in a reader.
    (out / "metrics.json").write_text(
        json.dumps(report, indent=2, allow_nan=False) + "\n", encoding="utf-8"
    )
    (out / "summary.md").write_text(summary_markdown(report), encoding="utf-8")
    return report


Out = Annotated[
    Path, typer.Option("--out", help="folder for the figures, metrics.json, summary.md")
]
ScenarioPath = Annotated[
    Path | None,
    typer.Option("--scenario", help="scenario file (.toml or .json); default: the paper's"),
]
SeedFrom0 = Annotated[
    int | None, typer.Option("--seed", min=0, help="override the scenario's seed")
]
Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="no progress bar and no summary table")]
AsJson = Annotated[
    bool, typer.Option("--json", help="print the metrics as JSON instead of the table")
]
Seeds = Annotated[
    int | None,
    typer.Option(
        "--seeds",
        min=1,
        help="run the mission on N seeds (from --seed) and give each claim of summary.md its "
        "95% interval over them, and whether they settle it",
    ),
]
Workers = Annotated[
    int | None,
    typer.Option("--workers", min=1, help="--seeds: worker processes (default: one per core)"),
]


def reproduce(
    out: Out = DEFAULT_OUT,
    scenario_file: ScenarioPath = None,
    seed: SeedFrom0 = None,
    user_filter: Filters = None,
    quiet: Quiet = False,
    as_json: AsJson = False,
    seeds: Seeds = None,
    workers: Workers = None,
) -> None:
    """Regenerate the paper's figures 4-9 from the reference simulation."""
    scenario = scenario_from(scenario_file, seed, filters=user_filter)
    try:
        plan = seeds_plan(scenario, seeds) if seeds is not None else None
    except SweepError as err:
        raise fail(str(err)) from None
    report = reproduce_paper(
        scenario,
        output_folder(out),
        quiet=quiet,
        seeds=plan,
        workers=workers or cores(),
    )
    if as_json:
        typer.echo(json.dumps(report, indent=2, allow_nan=False))
    elif not quiet:
        print_summary(report, Console())


def register(app: typer.Typer) -> None:
    app.command()(reproduce)
