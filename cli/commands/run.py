"""`coopsense run`: the whole mission over Zenoh, with a summary table and figures.

With no arguments it runs the paper scenario in lockstep: an embedded router on a free loopback
port, the world, radio and fusion centre in one worker process, the sensors over `--procs`
worker processes. Exit codes: 0 done, 1 a part failed, 2 bad input, 130 interrupted (Ctrl-C,
or a Stop that another tool sent on admin/stop, which ends every part).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import tempfile
import time
from collections.abc import Callable, Coroutine, Iterator
from pathlib import Path
from typing import Annotated, Any, Literal

import typer
from rich.console import Console

from coopsense.cli.commands.common import (
    Animation,
    Filters,
    Out,
    ScenarioFile,
    Seed,
    fail,
    output_folder,
    run_until_signal,
    scenario_from,
)
from coopsense.cli.commands.connection import Connection, connection_options
from coopsense.cli.exits import EXIT_FAILED, EXIT_INTERRUPTED
from coopsense.cli.mission.animated import animation_ticks
from coopsense.cli.mission.orchestrate import EmulatorResult, run_emulated
from coopsense.cli.mission.stops import MissionStoppedError
from coopsense.cli.mission.supervisor import MissionFailedError
from coopsense.cli.reports.progress import ProgressBar
from coopsense.cli.reports.run_report import print_report, write_outputs
from coopsense.protocol.bus import BusError, local_endpoint
from coopsense.protocol.scenario import Scenario

DEFAULT_OUT = Path("out/run")


# the command's own options (the scenario's are in `common`, the connection's in `connection`)
Sensors = Annotated[int | None, typer.Option("--sensors", "-n", help="Number of sensors.")]
Ticks = Annotated[int | None, typer.Option("--ticks", help="Mission length in ticks.")]
Loss = Annotated[float | None, typer.Option("--loss", help="Loss probability p of the radio.")]
LossModel = Annotated[
    Literal["none", "bernoulli", "distance", "gilbert_elliott"] | None,
    typer.Option("--loss-model", help="Loss model (default bernoulli when --loss)."),
]
Maps = Annotated[
    str | None,
    typer.Option(
        "--maps",
        help="The filters every sensor runs: stream (the default), ratio, design1, "
        "design2, a comma-separated list of them, or all.",
    ),
]
Variant = Annotated[
    Literal["design1", "design2", "ratio", "stream"] | None,
    typer.Option(
        "--variant",
        help="The filter whose map is the answer (one of --maps; its map is "
        "<filter>-weighted, or stream).",
    ),
]
Timing = Annotated[
    Literal["lockstep", "realtime"] | None,
    typer.Option("--timing", help="lockstep, or realtime on the wall clock."),
]
TickRate = Annotated[float | None, typer.Option("--tick-rate", help="Real time: ticks per second.")]
LatencyMs = Annotated[
    float | None, typer.Option("--latency-ms", help="Real time: radio delay (ms).")
]
JitterMs = Annotated[
    float | None, typer.Option("--jitter-ms", help="Real time: +- on the delay (ms).")
]
ChannelCapacity = Annotated[
    float | None,
    typer.Option(
        "--channel-capacity",
        help="Bytes per second each receiver's channel carries, shared by the senders it hears "
        "(docs/DESIGN.md §4.5; unbounded when not given).",
        show_default=False,
    ),
]
FrameBytes = Annotated[
    str | None,
    typer.Option(
        "--frame-bytes",
        help="The streaming filter's largest round frame in bytes, 256 or more, or "
        "'unbounded': each frame carries its oldest changes first, as many as fit "
        "(docs/DESIGN.md §3.7; the scenario's consensus.frame_bytes, 5300, when not given).",
        show_default=False,
    ),
]
Procs = Annotated[
    int | None,
    typer.Option(
        "--procs",
        min=1,
        help="Sensor worker processes (when not given: the cores left after the world and the "
        "radio, at least one).",
        show_default=False,
    ),
]
AsJson = Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")]
Record = Annotated[
    Path | None,
    typer.Option(
        "--record",
        help="Record the mission into this .mcap file: `coopsense replay` rebuilds the "
        "summary from it, `coopsense inspect` lists it, Foxglove shows it.",
    ),
]
Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar or table.")]
View = Annotated[
    bool,
    typer.Option(
        "--view", help="Serve the mission to Foxglove as it runs (as `coopsense view` does)."
    ),
]
ViewHost = Annotated[str, typer.Option("--view-host", help="--view: the address to listen on.")]
ViewPort = Annotated[
    int, typer.Option("--view-port", help="--view: its port (0: a free one, said on stderr).")
]


@connection_options(only=("listen", "swarm"))
def run(
    conn: Connection,
    scenario: ScenarioFile = None,
    seed: Seed = None,
    sensors: Sensors = None,
    ticks: Ticks = None,
    loss: Loss = None,
    loss_model: LossModel = None,
    maps: Maps = None,
    variant: Variant = None,
    user_filter: Filters = None,
    timing: Timing = None,
    tick_rate: TickRate = None,
    latency_ms: LatencyMs = None,
    jitter_ms: JitterMs = None,
    channel_capacity: ChannelCapacity = None,
    frame_bytes: FrameBytes = None,
    procs: Procs = None,
    out: Out = DEFAULT_OUT,
    as_json: AsJson = False,
    quiet: Quiet = False,
    animation: Animation = True,
    record: Record = None,
    view: View = False,
    view_host: ViewHost = "127.0.0.1",
    view_port: ViewPort = 8765,
) -> None:
    """Run the mission over Zenoh: router, world, radio, fusion centre and sensors."""
    model = loss_model or ("bernoulli" if loss is not None else None)
    sc = scenario_from(
        scenario,
        seed,
        [
            ("--sensors", "sensors.count", sensors),
            ("--ticks", "ticks", ticks),
            ("--loss-model", "radio.loss.model", model),
            ("--loss", "radio.loss.p", loss),
            ("--maps", "consensus.maps", maps),
            ("--variant", "consensus.default_variant", variant),
            ("--timing", "emulator.timing", timing),
            ("--tick-rate", "emulator.tick_rate", tick_rate),
            ("--latency-ms", "radio.latency_ms", latency_ms),
            ("--jitter-ms", "radio.jitter_ms", jitter_ms),
            ("--channel-capacity", "radio.channel.capacity", channel_capacity),
            ("--frame-bytes", "consensus.frame_bytes", frame_bytes),
        ],
        filters=user_filter,
    )
    if record is not None:
        from coopsense.cli.mission.recording import recording_path  # noqa: PLC0415 - mcap, lazily

        if (why := recording_path(record)) is not None:
            raise fail(f"--record {record}: {why}")
        record = record.absolute()  # the world worker writes it
    output_folder(out)  # before the mission: a folder that cannot be written loses nothing
    name = conn.swarm_name
    endpoints = conn.bus(mode="router").listen
    started = time.monotonic()
    snapshots = animation_ticks(sc) if animation else []
    viewer = _viewer(name, view_host, view_port, quiet=quiet or as_json) if view else _none()
    with viewer as beside:
        result = _run_with_progress(
            sc,
            name,
            endpoints,
            procs,
            snapshots,
            quiet=quiet,
            as_json=as_json,
            record=record,
            beside=beside,
        )
    report = write_outputs(result, out, started, animation=animation)
    if not quiet:  # stderr too: a --json summary's reader sees it, and so does a log
        for warning in report["warnings"]:
            typer.echo(f"coopsense: warning: {warning}", err=True)
    if as_json:
        typer.echo(json.dumps(report, indent=2, allow_nan=False))
    elif not quiet:
        print_report(report, Console())


def _run_with_progress(
    sc: Scenario,
    name: str,
    endpoints: list[str],
    procs: int | None,
    snapshot_ticks: list[int],
    *,
    quiet: bool,
    as_json: bool,
    record: Path | None = None,
    beside: Beside | None = None,
) -> EmulatorResult:
    """Run the mission of `run` under a progress bar (none when `quiet` or `as_json`), taking
    every sensor's maps at `snapshot_ticks`, saying on stderr where the router listens (unless
    `quiet`), recording it into `record` (None: not recorded), running `beside` (a viewer)
    beside it; exits 1 when it fails, 130 when it is interrupted (Ctrl-C, or a Stop someone
    else sent on admin/stop)."""
    with ProgressBar("mission", quiet=quiet or as_json) as bar:

        def announce(endpoint: str) -> None:
            if not quiet:  # stderr: a --json summary on stdout stays parseable
                typer.echo(
                    f"coopsense: router on {endpoint}, swarm {name}: attach with "
                    f"`coopsense watch -e {local_endpoint(endpoint)} --swarm {name}`",
                    err=True,
                )

        async def mission(stop: asyncio.Event) -> int:
            run = run_emulated(
                sc,
                procs=procs,
                swarm=name,
                listen=endpoints,
                on_router=announce,
                progress=bar,
                stop=stop,
                snapshot_ticks=snapshot_ticks,
                record=record,
                during=beside,
            )
            holder.append(await run)
            return 0

        holder: list[EmulatorResult] = []
        try:
            code = run_until_signal(mission)
        except MissionFailedError as err:
            raise fail(f"the mission failed: {err}", EXIT_FAILED) from None
        except MissionStoppedError as err:
            said = f"the mission was {err}: every part ends at a Stop, so it has no outputs"
            raise fail(said, EXIT_INTERRUPTED) from None
        except BusError as err:
            raise fail(f"-l/--listen: {err}", EXIT_FAILED) from None
    if code == EXIT_INTERRUPTED or not holder:
        raise fail("interrupted; every worker was stopped", EXIT_INTERRUPTED)
    return holder[0]


Beside = Callable[[str, Any], Coroutine[Any, Any, None]]


@contextlib.contextmanager
def _none() -> Iterator[None]:
    yield None


@contextlib.contextmanager
def _viewer(swarm: str, host: str, port: int, *, quiet: bool) -> Iterator[Beside]:
    """`--view`: the port checked before the mission starts (a port in use exits 1 naming it,
    and nothing runs), and a viewer (`coopsense view`, in a process of its own) beside the
    mission, its output in a temporary log (a viewer that stops by itself says why)."""
    from coopsense.cli.commands.view import check_listen  # noqa: PLC0415 - foxglove, lazily
    from coopsense.cli.mission.view import viewer_beside  # noqa: PLC0415
    from coopsense.cli.mission.view_server import ViewError, free_port, probe_port  # noqa: PLC0415

    flags = ("--view-host", "--view-port")
    check_listen(host, port, flags)
    try:
        port = port or free_port(host, flags)  # 0: one chosen here, said, and given to the viewer
        probe_port(host, port, swarm, flags)
    except ViewError as err:
        raise fail(str(err), err.code) from None
    if not quiet:
        typer.echo(f"coopsense: serving the mission to Foxglove at ws://{host}:{port}", err=True)
    with tempfile.TemporaryDirectory(prefix="coopsense-view-") as tmp:
        log = Path(tmp) / "view.log"

        async def beside(reach: str, _plan: Any) -> None:
            await viewer_beside(reach, swarm, host, port, log)

        yield beside


def register(app: typer.Typer) -> None:
    app.command()(run)
