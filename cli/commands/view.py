"""`coopsense view`: serve a running swarm to Foxglove, live, over the Foxglove SDK's WebSocket
server (`cli.mission.view`).

It attaches with the usual connection options, learns the swarm's scenario from its world
(waiting for the world if it is not up yet; a `--scenario` given that disagrees is refused
naming the field), listens on `--host`:`--port` (127.0.0.1:8765, Foxglove's default) and serves
until Ctrl-C: in Foxglove, "Open connection", then "Foxglove WebSocket" at ws://HOST:PORT. It
runs niced (`VIEW_NICE`), below the swarm: on a machine the swarm shares, a busy moment delays
what Foxglove sees, never the swarm.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import os
from pathlib import Path
from typing import Annotated

import typer

from coopsense.agents.fusion import answer_map, scenario_maps
from coopsense.cli.commands.common import attach_scenario_options, fail, run_until_signal
from coopsense.cli.commands.connection import Connection, connection_options
from coopsense.cli.exits import EXIT_FAILED, EXIT_OK, EXIT_USAGE
from coopsense.cli.mission.attach import (
    Given,
    ScenarioMismatchError,
    has_sensors,
    settle,
    wait_for_scenario,
)
from coopsense.cli.mission.view import VIEW_NICE, serve
from coopsense.cli.mission.view_layout import layout
from coopsense.cli.mission.view_server import (
    DEFAULT_HOST,
    DEFAULT_PORT,
    FLAGS,
    Flags,
    ViewError,
    ViewOptions,
    open_view,
)
from coopsense.protocol.bus import Bus, BusConfig, BusError
from coopsense.protocol.keys import Keys
from coopsense.protocol.scenario import FILTERS, Scenario

Host = Annotated[str, typer.Option("--host", help="Address the WebSocket server listens on.")]
Port = Annotated[int, typer.Option("--port", help="Its port (0: a free one, said on stderr).")]
Interval = Annotated[
    float, typer.Option("--interval", help="Seconds between map fetches (1: a map a second).")
]
Timeout = Annotated[
    float, typer.Option("--timeout", help="Seconds each query waits for its answers.")
]
Agent = Annotated[
    int,
    typer.Option("--agent", "-a", help="The sensor whose map foxglove/maps/shown shows."),
]
Variant = Annotated[
    str | None,
    typer.Option(
        "--variant", help="Which of its maps (default: the scenario's answer, as in `map`)."
    ),
]
WriteLayout = Annotated[
    Path | None,
    typer.Option(
        "--write-layout",
        help="Write a Foxglove layout for this swarm's channels (live or recorded) to this "
        ".json file, its maps coloured on --scenario's field range, and exit.",
    ),
]
EverySensor = Annotated[
    bool,
    typer.Option("--every-sensor", help="Every sensor's maps too, on a channel each."),
]


def check_listen(host: str, port: int, flags: Flags = FLAGS) -> None:
    """Refuse an address or a port that cannot be listened on, naming its option."""
    if not host:
        raise fail(f"{flags[0]}: give an address to listen on, e.g. 127.0.0.1")
    if not 0 <= port <= 65535:
        raise fail(f"{flags[1]} {port}: a port is 0 to 65535")


def check_view_options(host: str, port: int, interval: float, timeout: float) -> None:
    """Refuse, before connecting, what cannot work whatever the swarm says."""
    check_listen(host, port)
    if not interval > 0:
        raise fail(f"--interval {interval:g}: must be a positive number of seconds")
    if not timeout > 0:
        raise fail(f"--timeout {timeout:g}: must be a positive number of seconds")


def check_choice(scenario: Scenario, swarm: str, agent: int, variant: str | None) -> str | None:
    """The map `variant` names (a filter's name stands for its answer map; None: the
    scenario's answer); a sensor the swarm does not have, or a map its sensors do not hold,
    is refused (ViewError, exit 2)."""
    if not 0 <= agent < scenario.sensors.count:
        raise ViewError(f"--agent {agent}: swarm {swarm} has {has_sensors(scenario)}", EXIT_USAGE)
    maps = scenario_maps(scenario.consensus)
    chosen = answer_map(variant) if variant in FILTERS else variant
    if chosen is not None and chosen not in maps:
        said = f"--variant {variant}: swarm {swarm}'s sensors hold {', '.join(maps)}"
        raise ViewError(said, EXIT_USAGE)
    return chosen


async def serve_swarm(
    config: BusConfig,
    swarm: str,
    given: Given,
    host: str,
    port: int,
    options: ViewOptions,
    stop: asyncio.Event,
) -> int:
    """Learn the scenario, start the server and serve until `stop` (ViewError when the
    server cannot listen, ScenarioMismatchError when `given` is not the swarm's)."""
    keys = Keys(swarm)
    served = open_view(host, port, swarm, options)  # first: a port in use loses no time
    try:
        typer.echo(
            f"coopsense: listening on {served.url} for Foxglove (Open connection > Foxglove "
            f"WebSocket); waiting for swarm {swarm}'s world on {config.where}",
            err=True,
        )
        async with await Bus.open(config) as bus:
            theirs = await wait_for_scenario(bus, keys, stop)
            if theirs is None:
                return EXIT_OK
            scenario = settle(given, theirs, swarm)
            variant = check_choice(scenario, swarm, options.agent, options.variant)
            chosen = dataclasses.replace(options, variant=variant)
            served.choice.variant = variant
            typer.echo(
                f"coopsense: serving swarm {swarm} ({scenario.sensors.count} sensors) at "
                f"{served.url}; Ctrl-C to stop",
                err=True,
            )
            await serve(bus, keys, scenario, served, chosen, stop)
    finally:
        served.close()
    return EXIT_OK


@connection_options()
@attach_scenario_options
def view(
    conn: Connection,
    given: Given,
    host: Host = DEFAULT_HOST,
    port: Port = DEFAULT_PORT,
    interval: Interval = 1.0,
    timeout: Timeout = 2.0,
    agent: Agent = 0,
    variant: Variant = None,
    every_sensor: EverySensor = False,
    write_layout: WriteLayout = None,
) -> None:
    """Serve a running swarm to Foxglove, live: sensors, links, leader, maps, counters."""
    if write_layout is not None:
        _write_layout(write_layout, conn.swarm_name, given.scenario)
        return
    check_view_options(host, port, interval, timeout)
    if agent < 0:
        raise fail(f"--agent {agent}: a sensor's id is 0 or more")
    name = conn.swarm_name
    conf = conn.bus()
    options = ViewOptions(interval, timeout, agent, variant, every_sensor)
    os.nice(VIEW_NICE)  # below the swarm's processes: on a busy machine they go first

    async def main(stop: asyncio.Event) -> int:
        return await serve_swarm(conf, name, given, host, port, options, stop)

    try:
        code = run_until_signal(main)
    except BusError as err:
        raise fail(f"cannot reach the swarm: {err}", EXIT_FAILED) from None
    except ScenarioMismatchError as err:
        raise fail(str(err), EXIT_USAGE) from None
    except ViewError as err:
        raise fail(str(err), err.code) from None
    raise typer.Exit(code)


def _write_layout(path: Path, swarm: str, scenario: Scenario) -> None:
    if path.suffix != ".json" or path.is_dir():
        raise fail(f"--write-layout {path}: name a .json file")
    text = json.dumps(layout(swarm, scenario), indent=2) + "\n"
    try:
        path.write_text(text)
    except OSError as err:
        raise fail(f"--write-layout {path}: {err.strerror or err}", EXIT_FAILED) from None
    typer.echo(f"wrote {path}: a Foxglove layout for swarm {swarm} (Layouts > Import from file)")


def register(app: typer.Typer) -> None:
    app.command()(view)
