"""`coopsense bench`: benchmarks that print their figures (they assert nothing)."""

from __future__ import annotations

import json
from typing import Annotated, Any, Literal

import typer
from rich.console import Console

from coopsense.cli.bench.bus import bench_bus
from coopsense.cli.bench.codec import bench_codec
from coopsense.cli.bench.help import bench_help
from coopsense.cli.bench.lockstep import bench_lockstep
from coopsense.cli.bench.realtime import bench_realtime
from coopsense.cli.bench.reference import bench_reference
from coopsense.cli.bench.traffic import bench_traffic
from coopsense.cli.reports.summary import json_safe
from coopsense.cli.reports.tables import fitted, rows_table

Which = Literal["all", "reference", "lockstep", "codec", "traffic", "bus", "realtime", "help"]


def register(app: typer.Typer) -> None:
    @app.command()
    def bench(
        which: Annotated[Which, typer.Argument(help="Which benchmark to run.")] = "all",
        ticks: Annotated[int, typer.Option("--ticks", min=1, help="Lockstep ticks.")] = 200,
        procs: Annotated[int, typer.Option("--procs", min=1, help="Sensor processes.")] = 2,
        sizes: Annotated[
            str, typer.Option("--sizes", help="Real time: swarm sizes, e.g. 10,20,40.")
        ] = "10,20,40,80,120,160,200",
        hog: Annotated[
            bool,
            typer.Option("--hog", help="Real time: keep one core busy all along (overload)."),
        ] = False,
        as_json: Annotated[bool, typer.Option("--json", help="Print JSON only.")] = False,
    ) -> None:
        """Measure the reference simulation, the emulators, the per-frame codec, the bus."""
        try:
            chosen = tuple(int(x) for x in sizes.split(",") if x.strip())
        except ValueError:
            raise typer.BadParameter(f"--sizes {sizes!r}: give sizes like 10,20,40") from None
        if not chosen or min(chosen) < 1:
            raise typer.BadParameter(f"--sizes {sizes!r}: every size must be at least 1")
        console = Console()
        report: dict[str, Any] = {}

        def show(title: str, rows: list[dict[str, Any]]) -> None:
            console.print(fitted(rows_table(title, rows), console))

        if which in ("all", "reference"):
            report["reference"] = ref = bench_reference()
            if not as_json:
                show("Reference: default mission", [ref["default_mission"]])
                show("Reference: scaling (no per-tick metrics)", ref["scaling"])
                show("Reference: growth exponents (y ~ x^k)", ref["growth"])
        if which in ("all", "lockstep"):
            report["lockstep"] = lock = bench_lockstep(ticks, procs)
            if not as_json:
                traffic = lock.pop("traffic_per_tick")
                show("Lockstep over Zenoh vs reference", [lock])
                show("Traffic per tick", [{"kind": k, "value": v} for k, v in traffic.items()])
                lock["traffic_per_tick"] = traffic
        if which in ("all", "codec"):
            report["codec"] = codec = bench_codec()
            if not as_json:
                show("Per frame of the paper mission (us)", codec["rows"])
        if which in ("all", "traffic"):
            report["traffic"] = traffic = bench_traffic()
            if not as_json:
                rows = [
                    {"kind": k, "bytes": v} for k, v in traffic["paper_mission_per_tick"].items()
                ]
                show("Paper mission: bytes per tick", rows)
                show("Large grid (100 sensors, 100 x 100)", [traffic["large_grid"]])
        if which in ("all", "bus"):
            report["bus"] = rows = bench_bus()
            if not as_json:
                show("Bus into asyncio vs raw zenoh-python", rows)
        if which in ("all", "realtime"):
            report["realtime"] = rt = bench_realtime(chosen, min(ticks, 60), procs, hog=hog)
            if not as_json:
                show("Real time: n against the wall clock", rt["curve"])
                summary = {k: v for k, v in rt.items() if k != "curve"}
                show("Real time: summary", [summary])
        if which in ("all", "help"):
            report["help"] = cli_help = bench_help()
            if not as_json:
                show("`coopsense --help`, fresh processes", [cli_help])
        if as_json:
            typer.echo(json.dumps(json_safe(report), indent=2, allow_nan=False))
