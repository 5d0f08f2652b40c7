"""What an emulated mission leaves behind (for `coopsense run` and `coopsense world --out`):
every figure for metrics.json, the warnings, the figures, maps.npz and the summary table."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rich.console import Console

from coopsense.agents.fusion import answer_map
from coopsense.broker_sim import metrics
from coopsense.broker_sim.field import cell_centres, field_values
from coopsense.cli.mission.animated import SHOWN_SENSOR
from coopsense.cli.mission.orchestrate import EmulatorResult
from coopsense.cli.mission.realtime_held import warning as realtime_warning
from coopsense.cli.mission.snapshot import map_of
from coopsense.cli.reports import figures
from coopsense.cli.reports.animation import AnimationError, Frame, write_gif
from coopsense.cli.reports.summary import (
    CENTRALIZED,
    fmt,
    json_safe,
    map_stats,
    pairs_table,
    variants_table,
)
from coopsense.cli.reports.tables import fitted
from coopsense.cli.reports.user_filters import user_filter_report

_LOGGED = ("kind", "tick", "wall", "sensors")


ANIMATION = "flock.gif"


def report_of(result: EmulatorResult, out: Path) -> dict[str, Any]:
    """Every figure of DESIGN.md §3.9 for the run, as plain JSON values."""
    sc = result.scenario
    truth = field_values(sc.field, cell_centres(sc.grid))
    observed = result.centralized_confidence > 0
    bar = (
        float(metrics.map_rmse(result.centralized, truth, observed)),
        float(metrics.max_error(result.centralized, truth, observed)),
    )
    variants = {v: map_stats(m, truth, observed, bar) for v, m in result.maps.items()}
    variants[CENTRALIZED] = map_stats(result.centralized, truth, observed, bar)
    r, d = sc.sensors.comm_range, sc.lattice_distance
    alive = result.alive[: result.ticks]
    shapes = metrics.living_formations(result.trajectory, result.leader, alive, r, d)
    radio = result.radio
    report: dict[str, Any] = json_safe(
        {
            "scenario": {
                "name": sc.name,
                "seed": sc.seed,
                "sensors": sc.sensors.count,
                "cells": sc.grid.n_cells,
                "ticks": result.ticks,
                "timing": sc.emulator.timing,
                "loss": sc.radio.loss.model_dump(),
            },
            "default_variant": answer_map(sc.consensus.answer),
            "variants": variants,
            "user_filters": user_filter_report(result),
            "swarm": _swarm(shapes, observed, alive),
            "radio": {
                "frames_sent": int(radio.sent.sum()),
                "frames_delivered": int(radio.delivered.sum()),
                "frames_dropped": int(radio.dropped.sum()),
                "frames_lost_to_channel": int(radio.channel.sum()),
                "rejected": radio.rejected,
            },
            "late_controls": int(result.late.sum()),
            # as the world logged them: each injected fault, and each sensor gone or back
            "faults": [_logged(f) for f in result.faults],
            "information": _information(result),
            "realtime": result.realtime(),
            "traffic": result.traffic(),
            "frame_budget": result.budget(),
            "processes": {"sensor_processes": result.procs, "restarts": result.restarts},
            "wall_seconds": result.wall_seconds,
            "ticks_per_second": result.ticks_per_second,
            "out": str(out),
        }
    )
    largest = [1.0 if s is None else s.largest_component for s in shapes]
    n = sc.sensors.count
    report["warnings"] = warnings_of(n, result.alive_at_end, result.faults, largest)
    if sc.emulator.timing == "realtime" and (late := realtime_warning(result.realtime())):
        report["warnings"].append(late)
    return report


def _swarm(
    shapes: list[metrics.Formation | None], observed: NDArray[np.bool_], alive: NDArray[np.bool_]
) -> dict[str, Any]:
    """The flock's figures over the mission: `shapes`, the formation per tick of the sensors
    in the mission then (`metrics.living_formations`), and apart from them how many were out
    (`alive`, per tick and sensor). Coverage is of the cells the fusion centre had readings
    of (`observed`), which only sensors in the mission take."""
    living = [s for s in shapes if s is not None]
    after_100 = [s for s in shapes[100:] if s is not None]
    out = alive.shape[1] - alive.sum(axis=1)  # per tick, the sensors out of the mission
    return {
        "coverage": metrics.coverage(observed),
        "min_largest_component_fraction": min((s.largest_component for s in living), default=None),
        "min_algebraic_connectivity": min((s.algebraic_connectivity for s in living), default=None),
        "min_inter_sensor_distance": min((s.min_distance for s in living), default=None),
        "final_lattice_energy": living[-1].lattice_energy if living else None,
        "max_tracking_error_after_100_ticks": max(
            (s.tracking_error for s in after_100), default=None
        ),
        "most_sensors_out": int(out.max(initial=0)),
        "sensors_out_at_end": int(out[-1]) if len(out) else 0,
    }


def _information(result: EmulatorResult) -> dict[str, Any]:
    """The streaming filter's information over the mission (DESIGN.md §3.5, §7.2): the
    swarm's median share of the fusion centre's per cell at the end, the books, and every
    crash with what it took (its own unsaved readings) and what it held (its loss before
    undos)."""
    crashes = result.crashes()
    return {
        "swarm_share_of_centre_median": result.information_share(),
        "books_error": result.mass_error() if result.running_books() else None,
        "stranded_share": result.stranded_mass(),
        "restored_share": result.restored_mass(),
        "crashes_took_share": sum(c["took_share"] for c in crashes),
        "crashes_held_share": sum(c["held_share"] for c in crashes),
        "crashes": crashes,
    }


def _logged(fault: dict[str, Any]) -> dict[str, Any]:
    """A fault as the world logged it: its kind, tick, time and sensors first, then whatever
    else it says."""
    first = {k: fault[k] for k in _LOGGED if k in fault}
    return first | {k: v for k, v in fault.items() if k not in _LOGGED and v not in (None, [], "")}


def warnings_of(
    n: int, alive_at_end: list[int], faults: list[dict[str, Any]], largest: list[float]
) -> list[str]:
    """What makes a mission's maps not what they seem, each naming its tick and metric: a
    flock that split (`largest`, per tick, its largest connected component's share of the
    sensors in the mission then: one out of it is not part of the flock), or maps built by
    fewer of the `n` sensors than started (`alive_at_end`; `faults` as the world logged them
    say when each went)."""
    said = []
    split = [t for t, share in enumerate(largest) if share < 1.0]
    if split:
        worst = min(split, key=lambda t: largest[t])
        said.append(
            f"the flock split: from tick {split[0]} on {len(split)} of {len(largest)} ticks, "
            f"its largest connected component fell to {largest[worst]:.2f} of the sensors "
            f"at tick {worst} (swarm.min_largest_component_fraction)"
        )
    if len(alive_at_end) < n:
        gone = sorted(set(range(n)) - set(alive_at_end))
        ticks = {i: f["tick"] for f in faults if f["kind"] == "gone" for i in f["sensors"]}
        when = ", ".join(f"{i} at tick {ticks[i]}" if i in ticks else str(i) for i in gone)
        said.append(
            f"maps built by {len(alive_at_end)} of the {n} sensors that started: "
            f"gone {when} (scenario.sensors, alive at the end)"
        )
    return said


def write_figures(result: EmulatorResult, out: Path) -> list[Path]:
    sc, i = result.scenario, SHOWN_SENSOR
    grid = sc.grid
    truth = field_values(sc.field, cell_centres(grid))
    default = answer_map(sc.consensus.answer)
    shown = {f"{default}, sensor {i}": result.maps[default][i]}
    if "design2-weighted" in result.maps and default != "design2-weighted":
        shown[f"design2-weighted (paper), sensor {i}"] = result.maps["design2-weighted"][i]
    for name in sc.consensus.user_maps:  # a user filter's map beside centralized
        shown[f"{name}, sensor {i}"] = result.maps[name][i]
    shown["centralized fusion"] = result.centralized
    written = figures.truth_and_maps(out / "truth_and_maps.png", grid, truth, shown)
    written += figures.error_surfaces(out / "error.png", grid, truth, shown, kind="heatmap")
    written += figures.confidence_maps(
        out / "confidence.png",
        grid,
        {
            f"{default}, sensor {i}": result.confidence[default][i],
            "centralized fusion: sum of 1/V": result.centralized_confidence,
        },
    )
    written += figures.trajectories(
        out / "trajectories.png", grid, truth, result.trajectory, result.leader
    )
    return written


def flock_frames(result: EmulatorResult, sensor: int = SHOWN_SENSOR) -> list[Frame]:
    """The animation's frames: at every snapshot `sensor` (default SHOWN_SENSOR) answered, and
    at the end if it was alive then, its answer map, the sensors where they were after that
    many ticks and the leader at the start of the next."""
    variant = answer_map(result.scenario.consensus.answer)
    taken: dict[int, NDArray[np.float64]] = {}
    for replies in result.snapshots.values():
        for reply in replies:
            if reply.source == f"sensor/{sensor}" and variant in reply.variants:
                taken[reply.tick + 1] = map_of(reply, variant)[0]  # tick: the last it finished
    if sensor in result.alive_at_end:
        taken[result.ticks] = result.maps[variant][sensor]
    last, frames = len(result.trajectory) - 1, []
    for tick, values in sorted(taken.items()):
        t = min(tick, last)
        leader = result.leader[min(t, len(result.leader) - 1), :2] if len(result.leader) else None
        frames.append(Frame(t, result.trajectory[t, :, :2], leader, values))
    return frames


def write_animation(result: EmulatorResult, out: Path) -> list[Path]:
    """`out`/flock.gif from `flock_frames`, on the true field's colour range (that of fig 5's
    original); nothing when there are no frames. Raises AnimationError as `write_gif`."""
    frames = flock_frames(result)
    if not frames:
        return []
    sc = result.scenario
    truth = field_values(sc.field, cell_centres(sc.grid))
    return write_gif(
        out / ANIMATION,
        sc.grid,
        frames,
        leader_path=result.leader,
        vrange=figures.finite_range([truth]),
        ticks=result.ticks,
        label=f"sensor {SHOWN_SENSOR}'s map ({answer_map(sc.consensus.answer)})",
    )


def _ids(ids: list[int]) -> str:
    return f"sensors {', '.join(map(str, ids))}" if ids else ""


def write_outputs(
    result: EmulatorResult, out: Path, started: float, *, animation: bool = False
) -> dict[str, Any]:
    """Write a finished mission's metrics.json, figures and maps.npz into `out`, and with
    `animation` (default False) flock.gif from its snapshots (`write_animation`); return the
    report (`started`: the command's start, on the monotonic clock). An animation that cannot
    be written is a warning: the mission's other outputs are still written."""
    out.mkdir(parents=True, exist_ok=True)
    report = report_of(result, out)
    report["figures"] = [p.name for p in write_figures(result, out)]
    report["animation"] = None
    if animation:
        try:
            report["animation"] = next((p.name for p in write_animation(result, out)), None)
        except AnimationError as err:
            report["warnings"].append(f"no animation: {err}")
    report["command_seconds"] = time.monotonic() - started
    arrays: dict[str, Any] = dict(result.maps)
    arrays |= {"centralized": result.centralized, "trajectory": result.trajectory}
    np.savez_compressed(out / "maps.npz", **arrays)
    (out / "metrics.json").write_text(json.dumps(report, indent=2, allow_nan=False) + "\n")
    return report


def print_report(report: dict[str, Any], console: Console) -> None:
    for warning in report["warnings"]:
        console.print(f"[bold yellow]warning:[/] {warning}", highlight=False)
    title = "Map error (per-sensor mean, worst; /C: over centralized)"
    console.print(fitted(variants_table(report["variants"], title), console))
    swarm = [[k.replace("_", " "), fmt(v)] for k, v in report["swarm"].items()]
    radio = report["radio"]
    swarm += [
        [
            "frames sent / delivered / dropped",
            f"{radio['frames_sent']} / {radio['frames_delivered']} / {radio['frames_dropped']}",
        ],
        ["deliveries lost to the channel", str(radio["frames_lost_to_channel"])],
        ["messages rejected", str(sum(radio["rejected"].values()))],
        ["ticks per second", fmt(report["ticks_per_second"])],
    ]
    console.print(fitted(pairs_table(swarm, "Swarm and radio"), console))
    if report["faults"]:
        rows = [
            [f"tick {f['tick']}", f"{f['kind']} {_ids(f.get('sensors', []))}".strip()]
            for f in report["faults"]
        ]
        console.print(fitted(pairs_table(rows, "Faults and the swarm's answers"), console))
    for name, said in report["user_filters"].items():
        diff = said["reference_max_difference"]
        failed = ", ".join(f"{k} {v}" for k, v in said["failures"].items() if v) or "no failures"
        versus = "not compared" if diff is None else f"max |reference - emulator| {fmt(diff)}"
        console.print(f"user filter {name}: {versus}; {failed}", highlight=False)
    console.print(f"default map: {report['default_variant']}; outputs in {report['out']}")
