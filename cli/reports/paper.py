"""The paper's figures 4-9 and the summary of `coopsense reproduce` (summary.md, the table)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rich import box
from rich.console import Console
from rich.table import Table

from coopsense.broker_sim.consensus_demo import FIG4_FILTERS, ConsensusDemo
from coopsense.broker_sim.reference import ReferenceResult
from coopsense.cli.mission.paper import (
    NORMAL_VARIANT,
    PAPER_VARIANT,
    SHOWN_SENSOR,
)
from coopsense.cli.reports import figures
from coopsense.cli.reports.claims import claims_markdown, claims_table
from coopsense.cli.reports.summary import (
    VARIANT_COLUMNS,
    fmt,
    md_table,
    pairs_table,
    variant_rows,
    variants_table,
)
from coopsense.cli.reports.tables import fitted
from coopsense.protocol.scenario import Scenario

FloatArray = NDArray[np.float64]

FIGURE_NAMES = {
    "fig4": "fig4_consensus_convergence.png",
    "fig5": "fig5_truth_and_map.png",
    "fig6": "fig6_flock_snapshots.png",
    "fig7": "fig7_error_by_cell.png",
    "fig8": "fig8_error_surfaces.png",
    "fig8_heatmap": "fig8_error_heatmaps.png",
    "fig9": "fig9_confidence.png",
    "trajectories": "trajectories.png",
}


def write_figures(
    out: Path,
    result: ReferenceResult,
    snapshots: list[tuple[int, FloatArray]],
    demo: ConsensusDemo,
) -> list[Path]:
    """Every figure into `out`; the paths written, fig 4 first."""
    written = _write_fig4(out, result.scenario, demo)
    return written + _write_mission_figures(out, result, snapshots)


def _write_fig4(out: Path, sc: Scenario, demo: ConsensusDemo) -> list[Path]:
    """Fig 4: the filters converging at one cell (`broker_sim.consensus_demo`)."""
    demo_labels = {
        "design1": f"CF1 weight design 1 (eq 16), c1w = {demo.c1w:.3g}",
        "design2": f"CF1 weight design 2 (eq 22), c2w = {demo.c2w:.3g}",
        "ratio": "ratio filter (Metropolis on m/V and 1/V)",
    }
    return figures.consensus_convergence(
        out / FIGURE_NAMES["fig4"],
        sc.grid,
        demo.positions,
        demo.cell,
        sc.sensors.comm_range,
        sc.sensors.sensing_range,
        {demo_labels[f]: demo.histories[f] for f in FIG4_FILTERS},
        {demo_labels[f]: demo.limits[f] for f in FIG4_FILTERS},
        demo.errors,
        truth=demo.truth,
    )


def _write_mission_figures(
    out: Path, result: ReferenceResult, snapshots: list[tuple[int, FloatArray]]
) -> list[Path]:
    """Figs 5-9 and the trajectories, from the reference mission."""
    sc = result.scenario
    grid = sc.grid
    i = SHOWN_SENSOR
    names = FIGURE_NAMES
    paper = f"Algorithm 1, weighted average (CF1 design 2), sensor {i}"
    normal = f"Algorithm 1, normal average (CF1 design 2), sensor {i}"
    ratio = f"ratio filter, weighted average, sensor {i}"
    if sc.consensus.default_variant == "ratio":
        ratio += " (the default)"
    # the user filters' maps go beside ours wherever maps are compared
    yours = {
        f"{name} (your filter), sensor {i}": result.maps[name][i] for name in sc.consensus.user_maps
    }
    compared = {
        normal: result.maps[NORMAL_VARIANT][i],
        "centralized fusion": result.centralized,
        paper: result.maps[PAPER_VARIANT][i],
        ratio: result.maps["ratio-weighted"][i],
        **yours,
    }
    written = figures.truth_and_maps(
        out / names["fig5"],
        grid,
        result.truth,
        {paper: result.maps[PAPER_VARIANT][i], ratio: result.maps["ratio-weighted"][i], **yours},
    )
    written += figures.flock_snapshots(
        out / names["fig6"],
        grid,
        result.trajectory,
        result.leader,
        snapshots,
        vrange=(float(np.min(result.truth)), float(np.max(result.truth))),
        title=f"The flock building the map (fig 6): {paper}",
    )
    written += figures.error_profiles(out / names["fig7"], grid, result.truth, compared)
    written += figures.error_surfaces(out / names["fig8"], grid, result.truth, compared)
    written += figures.error_surfaces(
        out / names["fig8_heatmap"], grid, result.truth, compared, kind="heatmap"
    )
    confidence = {
        f"Algorithm 1 (design 2), sensor {i}: sum of W (eq 28)": result.confidence[PAPER_VARIANT],
        f"ratio filter, sensor {i}: sum of W": result.confidence["ratio-weighted"],
    }
    written += figures.confidence_maps(
        out / names["fig9"],
        grid,
        {
            **{label: conf[i] for label, conf in confidence.items()},
            "centralized fusion: sum of 1/V": result.centralized_confidence,
        },
    )
    written += figures.trajectories(
        out / names["trajectories"], grid, result.truth, result.trajectory, result.leader
    )
    return written


def _rows(report: Mapping[str, Any]) -> dict[str, list[list[str]]]:
    """The summary's tables as rows of text, shared by the terminal and summary.md."""
    variants = variant_rows(report["variants"])
    swarm = [[k.replace("_", " "), fmt(v)] for k, v in report["swarm"].items()]
    fig4 = report["fig4"]
    conv = [
        [f, fmt(fig4["iterations_to_converge"][f]), fmt(fig4["limits"][f])] for f in FIG4_FILTERS
    ]
    return {"variants": variants, "swarm": swarm, "fig4": conv}


def summary_markdown(report: Mapping[str, Any]) -> str:
    rows = _rows(report)
    sc, fig4, wall = report["scenario"], report["fig4"], report["wall_time_s"]
    header = ["variant", *(label for label, _, _ in VARIANT_COLUMNS)]
    parts = [
        f"# coopsense reproduce: scenario `{sc['name']}`, seed {sc['seed']}",
        "",
        f"{sc['sensors']} sensors, {sc['cells']} cells, {sc['ticks']} ticks, "
        f"L = {sc['iterations_per_tick']} consensus iterations per tick.",
        "",
        "## Map error against the truth, per variant",
        "",
        "Per-sensor mean and worst over all sensors, over the cells the swarm observed; a cell a "
        "sensor knows nothing of counts as estimate 0. /C: ratio to the centralized fusion's "
        "value. known cells: the smallest share of observed cells that a sensor has an estimate "
        f"of. The figures show sensor {report['shown_sensor']}'s maps; Algorithm 1 of the paper "
        f"is `{report['paper_variant']}` (normal average: `{report['normal_variant']}`).",
        "",
        md_table(header, rows["variants"]),
        "",
        "## The swarm",
        "",
        md_table(["metric", "value"], rows["swarm"]),
        "",
        f"## Fig 4: {fig4['sensors']} sensors at cell {fig4['cell_index']} "
        f"(F = {fig4['true_value']:.4g})",
        "",
        f"Iterations until max_i |x_i - limit| < {fig4['tolerance']:g} "
        f"(n/a: not within {fig4['max_iterations']}). Plain average of the readings "
        f"{fig4['plain_average']:.4g}, weighted average of eq 8 "
        f"{fig4['weighted_average_eq8']:.4g}; "
        f"c1w = {fig4['c1w']:.3g}, c2w = {fig4['c2w']:.3g}.",
        "",
        md_table(["filter", "iterations", "limit"], rows["fig4"]),
        "",
        *([claims_markdown(report["claims"])] if "claims" in report else []),
        "## Wall time (s)",
        "",
        md_table(["part", "seconds"], [[k, fmt(v)] for k, v in wall.items()]),
        "",
        "## Figures",
        "",
        *(f"- `{name}`" for name in report["figures"]),
        "",
    ]
    return "\n".join(parts)


def print_summary(report: Mapping[str, Any], console: Console) -> None:
    rows = _rows(report)
    title = "Map error (per-sensor mean, worst; /C: over centralized)"
    console.print(fitted(variants_table(report["variants"], title), console))
    console.print(fitted(pairs_table(rows["swarm"], "Swarm"), console))
    conv = Table(title=f"Fig 4: iterations to {report['fig4']['tolerance']:g}", box=box.SIMPLE_HEAD)
    for col in ("filter", "iterations", "limit"):
        conv.add_column(col, justify="left" if col == "filter" else "right")
    for row in rows["fig4"]:
        conv.add_row(*row)
    console.print(fitted(conv, console))
    if "claims" in report:
        console.print(fitted(claims_table(report["claims"]), console))
    wall = report["wall_time_s"]
    console.print(
        f"reference run {wall['reference_run']:.2f} s, whole command {wall['total']:.2f} s; "
        f"{len(report['figures'])} figures, metrics.json and summary.md in {report['out']}"
    )
