"""`coopsense replay FILE.mcap` and `coopsense inspect FILE.mcap`: a recording, no swarm.

`replay` rebuilds what `coopsense run` wrote at the mission's end (the summary, metrics.json,
the figures, maps.npz) from a recording made with `--record`, by the run's own report code;
`inspect` prints what the recording holds. A path that is not a file, or a file that is not a
whole coopsense recording, is a one-line error, exit code 2.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich import box
from rich.console import Console
from rich.table import Table

from coopsense.cli.commands.common import Animation, Out, fail, output_folder
from coopsense.cli.mission.replay import (
    Contents,
    RecordingError,
    read_recording,
    result_of_recording,
)
from coopsense.cli.reports.run_report import print_report, write_outputs
from coopsense.cli.reports.summary import fmt, pairs_table
from coopsense.cli.reports.tables import fitted

DEFAULT_OUT = Path("out/replay")

File = Annotated[Path, typer.Argument(help="A recording made with --record (.mcap).")]
AsJson = Annotated[bool, typer.Option("--json", help="Print it as JSON.")]
Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="No table.")]


def _read(file: Path) -> Contents:
    """The recording at `file`, or the one-line error (exit 2) saying why it is not one."""
    if not file.is_file():
        raise fail(f"{file}: {'is a folder' if file.is_dir() else 'no such file'}")
    try:
        with file.open("rb") as stream:
            return read_recording(stream)
    except RecordingError as err:
        raise fail(f"{file}: {err}") from None
    except OSError as err:
        raise fail(f"{file}: {err.strerror or err}") from None


def replay(
    file: File,
    out: Out = DEFAULT_OUT,
    as_json: AsJson = False,
    quiet: Quiet = False,
    animation: Animation = True,
) -> None:
    """Rebuild a recorded mission's summary, metrics.json, figures and GIF, without a swarm."""
    started = time.monotonic()
    output_folder(out)
    contents = _read(file)
    try:
        result = result_of_recording(contents)
    except RecordingError as err:
        raise fail(f"{file}: {err}") from None
    # what `run` writes, by the same code: the animation from the shown sensor's maps that
    # the recorder took at the same ticks as `run` takes its snapshots
    report = write_outputs(result, out, started, animation=animation)
    if as_json:
        typer.echo(json.dumps(report, indent=2, allow_nan=False))
    elif not quiet:
        print_report(report, Console())


def inspect_summary(contents: Contents) -> dict[str, Any]:
    """What `inspect` prints: the swarm, sensors, ticks, time span, whether the recording has
    its end, and every channel (topic, family, encoding, schema, messages)."""
    span = (contents.end_ns - contents.start_ns) / 1e9 if contents.messages else 0.0
    return {
        "swarm": contents.swarm,
        "sensors": contents.scenario.sensors.count,
        "cells": contents.scenario.grid.n_cells,
        "ticks": contents.last_tick,
        "alive_at_end": contents.final_ids,
        "has_end": bool(contents.replies) and contents.final_ids is not None,
        "messages": contents.messages,
        "start_ns": contents.start_ns,
        "end_ns": contents.end_ns,
        "seconds": span,
        "channels": [vars(c) for c in contents.channels],
    }


def inspect(file: File, as_json: AsJson = False) -> None:
    """Print what a recording holds: channels, schemas, message counts, time span, ticks."""
    summary = inspect_summary(_read(file))
    if as_json:
        typer.echo(json.dumps(summary, indent=2))
        return
    console = Console()
    rows = [
        [key.replace("_", " "), fmt(summary[key])]
        for key in ("swarm", "sensors", "cells", "ticks", "has_end", "messages", "seconds")
    ]
    console.print(fitted(pairs_table(rows, f"{file}"), console))
    prefix = f"coopsense/{summary['swarm']}/"
    table = Table(title=f"channels (topics under {prefix})", box=box.SIMPLE_HEAD)
    table.add_column("topic", overflow="fold")
    table.add_column("messages", justify="right")
    table.add_column("encoding")
    table.add_column("schema", overflow="fold")
    for c in sorted(summary["channels"], key=lambda c: c["topic"]):
        topic = c["topic"].removeprefix(prefix)
        table.add_row(topic, str(c["messages"]), c["encoding"], c["schema"] or "-")
    console.print(table)


def register(app: typer.Typer) -> None:
    app.command()(replay)
    app.command()(inspect)
