"""`coopsense bench`: benchmarks that print their figures (they assert nothing)."""

from __future__ import annotations

import importlib.util
import json
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal

import typer
from rich.console import Console

from coopsense.cli.bench.budget import bench_budget
from coopsense.cli.bench.bus import bench_bus
from coopsense.cli.bench.channel import bench_channel
from coopsense.cli.bench.codec import bench_codec
from coopsense.cli.bench.filters import bench_filters
from coopsense.cli.bench.flock import bench_flock
from coopsense.cli.bench.lockstep import bench_lockstep
from coopsense.cli.bench.realtime import bench_realtime
from coopsense.cli.bench.record import bench_record
from coopsense.cli.bench.reference import bench_reference
from coopsense.cli.bench.startup import bench_startup
from coopsense.cli.bench.sweep import bench_sweep
from coopsense.cli.bench.traffic import bench_traffic
from coopsense.cli.bench.view import bench_view
from coopsense.cli.commands.common import fail
from coopsense.cli.reports.summary import json_safe
from coopsense.cli.reports.tables import fitted, rows_table
from coopsense.cli.sweep.local import cores

Which = Literal[
    "all",
    "reference",
    "flock",
    "lockstep",
    "record",
    "filters",
    "codec",
    "traffic",
    "channel",
    "budget",
    "bus",
    "realtime",
    "view",
    "startup",
    "sweep",
]
# draws a table: its title, its rows
Show = Callable[[str, list[dict[str, Any]]], None]


WhichArg = Annotated[Which, typer.Argument(help="Which benchmark to run.")]
Ticks = Annotated[
    int, typer.Option("--ticks", min=1, help="Lockstep, record and filters (at most 60): ticks.")
]
Procs = Annotated[
    int | None,
    typer.Option(
        "--procs",
        min=1,
        help="Sensor processes (when not given: the cores left after the world and the radio, "
        "at least one); sweep: worker processes (when not given: the cores).",
        show_default=False,
    ),
]
Sizes = Annotated[
    str, typer.Option("--sizes", help="Real time and view: swarm sizes, e.g. 10,20,40.")
]
_ALL_SIZES = "10,20,40,80,120,160,200"
Hog = Annotated[
    bool,
    typer.Option("--hog", help="Real time: keep one core busy all along (overload)."),
]
AsJson = Annotated[bool, typer.Option("--json", help="Print JSON only.")]
Rounds = Annotated[
    int,
    typer.Option("--rounds", min=1, help="Record, filters and view: runs each way (alternated)."),
]
Seeds = Annotated[int, typer.Option("--seeds", min=1, help="Sweep: paper missions, one a seed.")]
Out = Annotated[Path, typer.Option("--out", help="Budget: the folder of its figure.")]
Short = Annotated[
    bool, typer.Option("--short", help="Flock: the missions' first passes only, not whole.")
]


def bench(
    which: WhichArg = "all",
    ticks: Ticks = 200,
    procs: Procs = None,
    sizes: Sizes = _ALL_SIZES,
    hog: Hog = False,
    short: Short = False,
    seeds: Seeds = 20,
    as_json: AsJson = False,
    rounds: Rounds = 2,
    out: Out = Path("out/bench"),
) -> None:
    """Measure the reference simulation, the emulators, the per-frame codec, the bus."""
    chosen = _parse_sizes(sizes)
    if which in ("all", "view") and importlib.util.find_spec("websockets") is None:
        raise fail("bench view: its client needs the websockets package (pip install '.[test]')")
    # the live view's cost: at 10 sensors (which holds real time here) and 20 unless told
    view_sizes = chosen if sizes != _ALL_SIZES else (10, 20)
    console = Console()

    def show(title: str, rows: list[dict[str, Any]]) -> None:
        console.print(fitted(rows_table(title, rows), console))

    # in the order they run, each with its tables in `_SHOWN`
    measures: dict[str, Callable[[], Any]] = {
        "reference": bench_reference,
        "flock": lambda: bench_flock(short=short),
        "lockstep": lambda: bench_lockstep(ticks, procs),
        "record": lambda: bench_record(ticks, procs, rounds),
        "filters": lambda: bench_filters(min(ticks, 60), rounds),
        "codec": bench_codec,
        "traffic": bench_traffic,
        "channel": bench_channel,
        "budget": lambda: bench_budget(out=out),
        "bus": bench_bus,
        "realtime": lambda: bench_realtime(chosen, min(ticks, 60), procs, hog=hog),
        "view": lambda: bench_view(view_sizes, min(ticks, 60), procs, rounds),
        "startup": bench_startup,
        "sweep": lambda: bench_sweep(seeds, procs or cores()),
    }
    report: dict[str, Any] = {}
    for name, measure in measures.items():
        if which in ("all", name):
            report[name] = measure()
            if not as_json:
                _SHOWN[name](report[name], show)
    if as_json:
        typer.echo(json.dumps(json_safe(report), indent=2, allow_nan=False))


def _parse_sizes(sizes: str) -> tuple[int, ...]:
    try:
        chosen = tuple(int(x) for x in sizes.split(",") if x.strip())
    except ValueError:
        raise typer.BadParameter(f"--sizes {sizes!r}: give sizes like 10,20,40") from None
    if not chosen or min(chosen) < 1:
        raise typer.BadParameter(f"--sizes {sizes!r}: every size must be at least 1")
    return chosen


# -- each benchmark's tables --------------------------------------------------------------


def _show_reference(ref: dict[str, Any], show: Show) -> None:
    show("Reference: the paper mission, whole", ref["default_mission"])
    show("Reference: scaling, the streaming filter alone (no per-tick metrics)", ref["scaling"])
    show("Reference: growth exponents (y ~ x^k)", ref["growth"])
    show("Reference: the scaling targets", ref["targets"])


def _show_flock(rows: list[dict[str, Any]], show: Show) -> None:
    show("The flock for any n (min distance / d, largest component, tracking)", rows)


def _show_lockstep(lock: dict[str, Any], show: Show) -> None:
    traffic = lock.pop("traffic_per_tick")
    show("Lockstep over Zenoh vs reference", [lock])
    show("Traffic per tick", [{"kind": k, "value": v} for k, v in traffic.items()])
    lock["traffic_per_tick"] = traffic


def _show_record(rec: dict[str, Any], show: Show) -> None:
    runs = [
        {"run": k + 1, "without --record": off, "with --record": on}
        for k, (off, on) in enumerate(
            zip(rec["ticks_per_s_without"], rec["ticks_per_s_with"], strict=True)
        )
    ]
    show("Lockstep ticks per second, alternated", runs)
    summary = {k: v for k, v in rec.items() if not k.startswith("ticks_per_s_")}
    show("What recording costs", [summary])


def _show_filters(rows: list[dict[str, Any]], show: Show) -> None:
    show("Our filters through the interface: CPU ms per tick, alone and with the copy", rows)


def _show_codec(codec: dict[str, Any], show: Show) -> None:
    show("Per frame of the paper mission (us)", codec["rows"])


def _show_traffic(traffic: dict[str, Any], show: Show) -> None:
    rows = [{"kind": k, "bytes": v} for k, v in traffic["paper_mission_per_tick"].items()]
    show("Paper mission: bytes per tick", rows)
    show("Large grid (100 sensors, 100 x 100)", [traffic["large_grid"]])


def _show_channel(rows: list[dict[str, Any]], show: Show) -> None:
    show("The channel: maps' RMSE over the centre's, by what a receiver's air carries", rows)


def _show_budget(budget: dict[str, Any], show: Show) -> None:
    show("The frame budget: maps' RMSE over the centre's, on an unlimited channel",
         budget["by_budget"])  # fmt: skip
    show("The paper mission: by the channel's capacity and the budget", budget["by_capacity"])
    show("The budget", [{"default_budget": budget["default_budget"], "figure": budget["figure"]}])


def _show_bus(rows: list[dict[str, Any]], show: Show) -> None:
    show("Bus into asyncio vs raw zenoh-python", rows)


def _show_realtime(rt: dict[str, Any], show: Show) -> None:
    show("Real time: n against the wall clock", rt["curve"])
    summary = {k: v for k, v in rt.items() if k != "curve"}
    show("Real time: summary", [summary])


def _show_view(view: dict[str, Any], show: Show) -> None:
    show("Live view: real-time runs with nothing, watch, a subscribed viewer beside", view["runs"])
    show("Live view: medians", view["summary"])


def _show_sweep(sweep: dict[str, Any], show: Show) -> None:
    show("Sweep: the paper mission, every filter, a seed per mission", sweep["runs"])
    summary = {k: v for k, v in sweep.items() if k != "runs"}
    show("Sweep: speed-up over one worker process", [summary])


def _show_startup(startup: dict[str, Any], show: Show) -> None:
    show("Start-up: `coopsense --help`, fresh processes", [startup])


_SHOWN: dict[str, Callable[[Any, Show], None]] = {
    "reference": _show_reference,
    "flock": _show_flock,
    "lockstep": _show_lockstep,
    "record": _show_record,
    "filters": _show_filters,
    "codec": _show_codec,
    "traffic": _show_traffic,
    "channel": _show_channel,
    "budget": _show_budget,
    "bus": _show_bus,
    "realtime": _show_realtime,
    "view": _show_view,
    "startup": _show_startup,
    "sweep": _show_sweep,
}


def register(app: typer.Typer) -> None:
    app.command()(bench)
