"""`coopsense map --agent I --out FILE`: one sensor's map from a running swarm, as PNG or JSON.

The file's suffix picks the format. The JSON holds the tick, the variant, the grid and its
shape, and the estimate and confidence as rows of the grid (row iy, column ix: the cell at
x = x_min + ix * hx, y = y_min + iy * hy), with null where the sensor knows nothing. The PNG
shows the estimate and the confidence over the area, unknown cells grey. The file appears
whole or not at all: it is written to a temporary file beside it, then renamed. The swarm says
its scenario (`cli.mission.attach`): no `--scenario` is needed.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Annotated

import typer

from coopsense.agents.fusion import answer_map
from coopsense.cli.commands.common import (
    attach_scenario_options,
    fail,
    run_until_signal,
)
from coopsense.cli.commands.connection import Connection, connection_options
from coopsense.cli.exits import EXIT_FAILED, EXIT_INTERRUPTED
from coopsense.cli.mission.attach import Given
from coopsense.cli.mission.fetch import FetchError, fetch_map
from coopsense.cli.mission.snapshot import pick_variant
from coopsense.cli.reports.map_file import write_map
from coopsense.protocol.bus import BusError
from coopsense.protocol.messages import MapReply
from coopsense.protocol.scenario import FILTERS, Scenario

FORMATS = (".png", ".json")


def _check_request(out: Path, agent: int, timeout: float) -> None:
    """Refuse, before connecting, what cannot work whatever the swarm says."""
    if out.suffix.lower() not in FORMATS:
        raise fail(f"--out {out}: the file must end in .png or .json")
    if out.is_dir():
        raise fail(f"--out {out} is a folder; name a .png or .json file")
    if agent < 0:
        raise fail(f"--agent {agent}: a sensor's id is 0 or more")
    if not timeout > 0:
        raise fail(f"--timeout {timeout:g}: must be a positive number of seconds")


Agent = Annotated[int, typer.Option("--agent", "-a", help="The sensor's id.")]
Out = Annotated[Path, typer.Option("--out", "-o", help="The file to write: .png or .json.")]
Variant = Annotated[
    str | None,
    typer.Option(
        "--variant",
        help="Which map: a filter (stream, ratio, design1, design2: its answer, as in "
        "`run --variant`) or one of its maps, e.g. ratio-normal (default: the "
        "scenario's answer).",
    ),
]
Timeout = Annotated[
    float, typer.Option("--timeout", help="Seconds to wait for the sensor's answer.")
]


@connection_options()
@attach_scenario_options
def map_(
    conn: Connection,
    given: Given,
    agent: Agent,
    out: Out,
    variant: Variant = None,
    timeout: Timeout = 10.0,
) -> None:
    """Fetch one sensor's map from a running swarm and write it as PNG or JSON."""
    _check_request(out, agent, timeout)
    name = conn.swarm_name
    conf = conn.bus()
    got: list[tuple[Scenario, MapReply]] = []

    async def main(stop: asyncio.Event) -> int:
        got.append(await fetch_map(conf, name, agent, given, timeout, stop))
        return 0

    try:
        code = run_until_signal(main)
    except BusError as err:
        raise fail(f"cannot reach the swarm: {err}", EXIT_FAILED) from None
    except FetchError as err:
        raise fail(str(err), err.code) from None
    if code == EXIT_INTERRUPTED or not got:
        raise fail("interrupted; nothing written", EXIT_INTERRUPTED)
    sc, reply = got[0]
    if variant in FILTERS:
        variant = answer_map(variant)
    chosen = variant if variant is not None else pick_variant(sc, reply.variants)
    if chosen is None or chosen not in reply.variants:
        raise fail(
            f"--variant {chosen!r}: sensor {agent} has no such map; "
            f"choose one of {', '.join(reply.variants)}"
        )
    try:
        write_map(out, name, agent, reply, chosen, sc.grid)
    except OSError as err:
        raise fail(f"cannot write {out}: {err.strerror or err}", EXIT_FAILED) from None
    known = int((reply.known[reply.variants.index(chosen)] > 0).sum())
    typer.echo(
        f"wrote {out}: sensor {agent}, {chosen} at tick {reply.tick}, "
        f"{known} of {sc.grid.n_cells} cells known"
    )


def register(app: typer.Typer) -> None:
    app.command("map")(map_)
