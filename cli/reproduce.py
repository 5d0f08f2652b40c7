"""`coopsense reproduce`: the paper's section 5 (figures 4-9) from the reference simulation.

What is drawn, and from which filter:
- fig 4: ten sensors around one cell (the cell where the field peaks), placed from the seed,
  running CF1 under weight design 1 and design 2, and the ratio filter, on their readings.
- figs 5-9: one reference mission. "Algorithm 1" of the paper is CF1 design 2 (the design the
  paper found faster) with CF2 and the weighted-average update (`design2-weighted`); its
  normal-average counterpart is `design2-normal`. Maps are those of one sensor (SHOWN_SENSOR);
  the metrics give the per-sensor mean and worst over all sensors.
Everything lands in one folder: the PNGs, `metrics.json` and `summary.md`.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
from numpy.typing import NDArray
from rich import box
from rich.console import Console
from rich.table import Table

from coopsense.agents.consensus import (
    consensus_step,
    design1_bound,
    design1_weights,
    design2_self_weights,
    design2_weights,
    metropolis_weights,
    ratio_estimate,
    self_weights,
)
from coopsense.agents.coverage import mission_ticks
from coopsense.agents.edges import Groups
from coopsense.broker_sim import metrics
from coopsense.broker_sim.field import cell_centres, field_values
from coopsense.broker_sim.geometry import directed_edges
from coopsense.broker_sim.reference import ReferenceResult, ReferenceSimulation
from coopsense.broker_sim.sensing import measurement_variance
from coopsense.cli import figures
from coopsense.cli.common import scenario_from
from coopsense.cli.progress import ProgressBar
from coopsense.cli.summary import (
    CENTRALIZED,
    VARIANT_COLUMNS,
    fmt,
    json_safe,
    map_stats,
    md_table,
    none_if_not_finite,
    pairs_table,
    variant_rows,
    variants_table,
)
from coopsense.cli.tables import fitted
from coopsense.protocol.scenario import FILTERS, Scenario

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

DEFAULT_OUT = Path("out/reproduce")
SHOWN_SENSOR = 0
PAPER_VARIANT = "design2-weighted"
NORMAL_VARIANT = "design2-normal"
# Fractions of the mission at which fig 6 takes its snapshots.
SNAPSHOT_FRACTIONS = (0.25, 0.5, 0.75, 1.0)
# Tracking error is measured once the flock has formed behind the leader.
TRACKING_SETTLE_TICKS = 100

FIG4_SENSORS = 10
FIG4_PLOT_ITERATIONS = 80
FIG4_TOLERANCE = 1e-3
# Design 1's weights are bounded by the smallest possible variance (19), so it can take
# thousands of iterations; past this many it is reported as not converged (null).
FIG4_MAX_ITERATIONS = 200_000
FIG4_FILTERS = ("design1", "design2", "ratio")
# Fig 4's draws (placement, then readings) come from generators of their own, seeded with
# (seed, this tag, purpose), so they never share a stream with the mission's.
_FIG4_STREAM = 4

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


# --------------------------------------------------------------------------- fig 4


@dataclass
class ConsensusDemo:
    """Fig 4's network, readings and each filter's run."""

    positions: FloatArray
    cell_index: int
    cell: FloatArray
    truth: float
    variance: FloatArray
    reading: FloatArray
    degree: FloatArray
    c1w: float
    c2w: float
    histories: dict[str, FloatArray]
    errors: dict[str, FloatArray]
    limits: dict[str, float]
    iterations: dict[str, int | None]


def _connected(n: int, src: IntArray, dst: IntArray) -> bool:
    once = src < dst
    return metrics.largest_component_fraction(n, src[once], dst[once]) == 1.0


def place_demo_sensors(scenario: Scenario, cell: FloatArray) -> FloatArray:
    """FIG4_SENSORS positions in a disc around `cell`, connected under r, from the seed alone.

    The disc lies inside the sensing range, so every sensor observes the cell (eq 4). Draws are
    repeated until the graph is connected and no two sensors are collided; the disc shrinks
    now and then so that a small r still gets a connected draw.
    """
    s = scenario.sensors
    rng = np.random.default_rng([scenario.seed, _FIG4_STREAM, 0])
    radius = min(0.9 * s.sensing_range, 1.2 * s.comm_range)
    for attempt in range(1, 100_001):
        if attempt % 500 == 0:
            radius *= 0.8
        rad = radius * np.sqrt(rng.random(FIG4_SENSORS))
        ang = 2.0 * np.pi * rng.random(FIG4_SENSORS)
        q = cell + np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
        gaps = np.linalg.norm(q[:, None, :] - q[None, :, :], axis=2)
        gaps[np.diag_indices(FIG4_SENSORS)] = np.inf
        if gaps.min() <= min(scenario.collision_distance, radius / 10):
            continue
        src, dst = directed_edges(q, s.comm_range)
        if _connected(FIG4_SENSORS, src, dst):
            return q
    raise RuntimeError("could not place a connected fig-4 network")  # pragma: no cover


def _dense(n: int, src: IntArray, dst: IntArray, w: FloatArray) -> FloatArray:
    """The weight matrix of eq 11, W[i, j] = w_ij, w_ii = 1 - sum_j w_ij."""
    mat = np.zeros((n, n))
    mat[dst, src] = w
    mat[np.diag_indices(n)] = self_weights(dst, w, n)
    return mat


def _consensus_limit(mat: FloatArray, x0: FloatArray) -> float:
    """lim W^l x0 = (pi . x0) 1, pi the left Perron vector (pi^T W = pi^T, sum 1).

    That is the plain average for design 1 (doubly stochastic) and a degree-weighted one for
    design 2 (row-stochastic only), which is SPEC 2.7's point.
    """
    vals, vecs = np.linalg.eig(mat.T)
    pi = np.real(vecs[:, int(np.argmin(np.abs(vals - 1.0)))])
    return float(pi @ x0 / pi.sum())


def _iterate(
    step: Callable[[FloatArray], FloatArray],
    state: FloatArray,
    estimate: Callable[[FloatArray], FloatArray],
    limit: float,
) -> tuple[FloatArray, FloatArray, int | None]:
    """Run a filter: (estimates of the first FIG4_PLOT_ITERATIONS, errors, iterations to 1e-3).

    errors[l] = max_i |x_i(l) - limit|; the run stops once it is below tolerance (and the plot
    has its iterations) or at FIG4_MAX_ITERATIONS.
    """
    history = [estimate(state)]
    errors = [float(np.max(np.abs(history[0] - limit)))]
    needed: int | None = 0 if errors[0] < FIG4_TOLERANCE else None
    for it in range(1, FIG4_MAX_ITERATIONS + 1):
        if needed is not None and it > FIG4_PLOT_ITERATIONS:
            break
        state = step(state)
        x = estimate(state)
        if it <= FIG4_PLOT_ITERATIONS:
            history.append(x)
        errors.append(float(np.max(np.abs(x - limit))))
        if needed is None and errors[-1] < FIG4_TOLERANCE:
            needed = it
    return np.asarray(history), np.asarray(errors), needed


def consensus_demo(scenario: Scenario) -> ConsensusDemo:
    """Fig 4: CF1 under both designs and the ratio filter, at one cell, by `consensus_step`.

    c_2^w is the scenario's. c_1^w is 0.9 of bound (19) at this network's largest degree: the
    scenario's default is sized for its whole swarm (n - 1 neighbours) and would slow design 1
    further for no reason. A c_1^w the scenario sets is used if it is within that bound too,
    since past it some w_ii < 0 and the filter need not converge.
    """
    s, n = scenario.sensors, FIG4_SENSORS
    centres = cell_centres(scenario.grid)
    truth = field_values(scenario.field, centres)
    k = int(np.argmax(truth))
    cell = centres[k]
    q = place_demo_sensors(scenario, cell)
    variance = measurement_variance(np.sum((q - cell) ** 2, axis=1), s.sensing_range, s.c_v)
    rng = np.random.default_rng([scenario.seed, _FIG4_STREAM, 1])
    reading = truth[k] + np.sqrt(variance) * rng.standard_normal(n)

    src, dst = directed_edges(q, s.comm_range)
    groups = Groups(dst, n)
    degree = np.bincount(dst, minlength=n).astype(np.float64)
    c1w = 0.9 * design1_bound(s.c_v, s.sensing_range, int(degree.max()))
    if scenario.consensus.c1w is not None:
        c1w = min(c1w, scenario.consensus.c1w)
    c2w = scenario.c2w
    w1 = design1_weights(variance[dst], variance[src], c1w)
    w2 = design2_weights(design2_self_weights(variance, c2w)[dst], degree[dst])
    wm = metropolis_weights(degree[dst], degree[src])

    def linear(w: FloatArray) -> Callable[[FloatArray], FloatArray]:
        return lambda x: consensus_step(x, groups, x[src], w)

    def identity(x: FloatArray) -> FloatArray:
        return x

    def ratio(ab: FloatArray) -> FloatArray:
        return ratio_estimate(ab[:, 0], ab[:, 1])

    inv = 1.0 / variance
    limits = {
        "design1": _consensus_limit(_dense(n, src, dst, w1), reading),
        "design2": _consensus_limit(_dense(n, src, dst, w2), reading),
        # Metropolis is doubly stochastic: a and b each go to their averages, a/b to eq 8.
        "ratio": float(np.sum(reading * inv) / np.sum(inv)),
    }
    runs = {
        "design1": _iterate(linear(w1), reading, identity, limits["design1"]),
        "design2": _iterate(linear(w2), reading, identity, limits["design2"]),
        "ratio": _iterate(
            linear(wm), np.column_stack([reading * inv, inv]), ratio, limits["ratio"]
        ),
    }
    return ConsensusDemo(
        positions=q,
        cell_index=k,
        cell=cell,
        truth=float(truth[k]),
        variance=variance,
        reading=reading,
        degree=degree,
        c1w=c1w,
        c2w=c2w,
        histories={f: runs[f][0] for f in FIG4_FILTERS},
        errors={f: runs[f][1] for f in FIG4_FILTERS},
        limits=limits,
        iterations={f: runs[f][2] for f in FIG4_FILTERS},
    )


# --------------------------------------------------------------------------- the mission


def run_mission(
    scenario: Scenario, progress: Callable[[int, int], None]
) -> tuple[ReferenceResult, list[tuple[int, FloatArray]], float]:
    """The reference mission, with fig 6's snapshots of the map being built, and its wall time.

    This is `run_reference(scenario, progress=...)` spelled out, so that the progress callback
    can see the simulation and copy the shown sensor's map at the snapshot ticks. Every filter
    runs, whatever the scenario's `consensus.maps`: the paper's figures compare them.
    """
    sim = ReferenceSimulation(scenario, filters=FILTERS)
    total = mission_ticks(scenario)
    wanted = {max(1, round(total * f)) for f in SNAPSHOT_FRACTIONS}
    snapshots: list[tuple[int, FloatArray]] = []

    def on_tick(done: int, of: int) -> None:
        progress(done, of)
        if done in wanted:
            snapshots.append((done, sim.maps()[PAPER_VARIANT][SHOWN_SENSOR].copy()))

    start = time.perf_counter()
    result = sim.run(progress=on_tick)
    return result, snapshots, time.perf_counter() - start


def mission_metrics(result: ReferenceResult) -> dict[str, Any]:
    """Per-variant map errors and the swarm's metrics (SPEC 2.12) of one mission."""
    truth, observed = result.truth, result.observed
    bar = (
        float(metrics.map_rmse(result.centralized, truth, observed)),
        float(metrics.max_error(result.centralized, truth, observed)),
    )
    variants = {v: map_stats(m, truth, observed, bar) for v, m in result.maps.items()}
    variants[CENTRALIZED] = map_stats(result.centralized, truth, observed, bar)
    rec = result.metrics
    settled = [
        e for t, e in zip(rec.tick, rec.tracking_error, strict=True) if t >= TRACKING_SETTLE_TICKS
    ]
    swarm = {
        "coverage": metrics.coverage(observed),
        "min_inter_sensor_distance": min(rec.min_distance, default=math.inf),
        "min_largest_component_fraction": min(rec.largest_component, default=math.nan),
        "min_algebraic_connectivity": min(rec.algebraic_connectivity, default=math.nan),
        "final_lattice_energy": rec.lattice_energy[-1] if rec.lattice_energy else math.nan,
        f"max_tracking_error_after_{TRACKING_SETTLE_TICKS}_ticks": max(settled, default=math.nan),
    }
    return {"variants": variants, "swarm": {k: none_if_not_finite(v) for k, v in swarm.items()}}


def demo_metrics(demo: ConsensusDemo) -> dict[str, Any]:
    """Fig 4's numbers: the network, each filter's limit and iterations to converge."""
    inv = 1.0 / demo.variance
    return {
        "sensors": FIG4_SENSORS,
        "cell_index": demo.cell_index,
        "cell": [float(c) for c in demo.cell],
        "true_value": demo.truth,
        "degree": [int(d) for d in demo.degree],
        "c1w": demo.c1w,
        "c2w": demo.c2w,
        "tolerance": FIG4_TOLERANCE,
        "max_iterations": FIG4_MAX_ITERATIONS,
        "plain_average": float(demo.reading.mean()),
        "weighted_average_eq8": float(np.sum(demo.reading * inv) / np.sum(inv)),
        "limits": demo.limits,
        "iterations_to_converge": demo.iterations,
    }


# --------------------------------------------------------------------------- outputs


def write_figures(
    out: Path,
    result: ReferenceResult,
    snapshots: list[tuple[int, FloatArray]],
    demo: ConsensusDemo,
) -> list[Path]:
    """Every figure into `out`; the paths written, fig 4 first."""
    sc = result.scenario
    grid = sc.grid
    i = SHOWN_SENSOR
    names = FIGURE_NAMES
    demo_labels = {
        "design1": f"CF1 weight design 1 (eq 16), c1w = {demo.c1w:.3g}",
        "design2": f"CF1 weight design 2 (eq 22), c2w = {demo.c2w:.3g}",
        "ratio": "ratio filter (Metropolis on m/V and 1/V)",
    }
    written = figures.consensus_convergence(
        out / names["fig4"],
        grid,
        demo.positions,
        demo.cell,
        sc.sensors.comm_range,
        sc.sensors.sensing_range,
        {demo_labels[f]: demo.histories[f] for f in FIG4_FILTERS},
        {demo_labels[f]: demo.limits[f] for f in FIG4_FILTERS},
        demo.errors,
        truth=demo.truth,
    )
    paper = f"Algorithm 1, weighted average (CF1 design 2), sensor {i}"
    normal = f"Algorithm 1, normal average (CF1 design 2), sensor {i}"
    ratio = f"ratio filter, weighted average, sensor {i}"
    if sc.consensus.default_variant == "ratio":
        ratio += " (the default)"
    compared = {
        normal: result.maps[NORMAL_VARIANT][i],
        "centralized fusion": result.centralized,
        paper: result.maps[PAPER_VARIANT][i],
        ratio: result.maps["ratio-weighted"][i],
    }
    written += figures.truth_and_maps(
        out / names["fig5"],
        grid,
        result.truth,
        {paper: result.maps[PAPER_VARIANT][i], ratio: result.maps["ratio-weighted"][i]},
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
    wall = report["wall_time_s"]
    console.print(
        f"reference run {wall['reference_run']:.2f} s, whole command {wall['total']:.2f} s; "
        f"{len(report['figures'])} figures, metrics.json and summary.md in {report['out']}"
    )


def reproduce_paper(scenario: Scenario, out: Path, *, quiet: bool = False) -> dict[str, Any]:
    """Run everything, write the figures, metrics.json and summary.md; return the metrics."""
    start = time.perf_counter()
    demo = consensus_demo(scenario)
    demo_seconds = time.perf_counter() - start
    with ProgressBar("reference run", quiet=quiet) as bar:
        result, snapshots, mission_seconds = run_mission(scenario, bar)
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
    report = json_safe(report)
    # allow_nan=False: a NaN that slipped past _json_safe fails here rather than in a reader.
    (out / "metrics.json").write_text(
        json.dumps(report, indent=2, allow_nan=False) + "\n", encoding="utf-8"
    )
    (out / "summary.md").write_text(summary_markdown(report), encoding="utf-8")
    return report


def register(app: typer.Typer) -> None:
    @app.command()
    def reproduce(
        out: Annotated[
            Path, typer.Option("--out", help="folder for the figures, metrics.json, summary.md")
        ] = DEFAULT_OUT,
        scenario_file: Annotated[
            Path | None,
            typer.Option("--scenario", help="scenario file (.toml or .json); default: the paper's"),
        ] = None,
        seed: Annotated[
            int | None, typer.Option("--seed", min=0, help="override the scenario's seed")
        ] = None,
        quiet: Annotated[
            bool, typer.Option("--quiet", "-q", help="no progress bar and no summary table")
        ] = False,
        as_json: Annotated[
            bool, typer.Option("--json", help="print the metrics as JSON instead of the table")
        ] = False,
    ) -> None:
        """Regenerate the paper's figures 4-9 from the reference simulation."""
        scenario = scenario_from(scenario_file, seed)
        report = reproduce_paper(scenario, out, quiet=quiet)
        if as_json:
            typer.echo(json.dumps(report, indent=2, allow_nan=False))
        elif not quiet:
            print_summary(report, Console())
