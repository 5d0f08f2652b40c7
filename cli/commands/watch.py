"""`coopsense watch`: a live table of a running swarm, one row per sensor.

Every `--interval` seconds it asks every sensor for its maps, the fusion centre for the
centralized map and the radio for its counts (each query bounded by `--timeout`), follows the
liveliness tokens, and redraws the table until Ctrl-C. `--once` prints one table (or, with
`--json`, one JSON document on one line) and exits; `--json` alone prints one such line per
refresh. On a terminal the table is redrawn in place (rich Live); on a pipe each refresh is
printed after the last.

Columns: the sensor's last completed tick, its neighbour count (a gauge the sensor reports;
"-" until it does), the fraction of the centre's known cells it knows, its map error (RMSE of
its map for the scenario's default variant against the centralized map over the cells the
centre knows, an unknown cell counting as 0, as in `coopsense run`), its disagreement (RMSE of
its map against the mean of all sensors' maps, over the cells it knows), the frames it took in
and sent, the deliveries to it that the radio dropped (loss, a partition), the messages it
refused (its stale-* and rejected-* counts), and whether its liveliness token is present.
Where the swarm's radio bounds its channel (`radio.channel`), also the kilobytes of the frames
it sent and the deliveries to it its channel had no room for (`chan`); `--json` always has
both (`bytes_out`, `channel`).

The swarm's world says the scenario it runs (`cli.mission.attach`): no `--scenario` is needed,
and one given that disagrees with the swarm's is refused naming the field.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from typing import Annotated

import typer
from rich.console import Console, Group
from rich.live import Live
from rich.text import Text

from coopsense.cli.commands.common import (
    attach_scenario_options,
    fail,
    run_until_signal,
)
from coopsense.cli.commands.connection import Connection, connection_options
from coopsense.cli.exits import EXIT_FAILED, EXIT_OK, EXIT_USAGE
from coopsense.cli.mission.attach import Given, ScenarioMismatchError, settle, swarm_scenario
from coopsense.cli.mission.snapshot import Presence, Snapshot, take_snapshot
from coopsense.cli.reports.tables import fitted
from coopsense.cli.reports.watch_table import render
from coopsense.protocol.bus import Bus, BusConfig, BusError
from coopsense.protocol.keys import Keys
from coopsense.protocol.scenario import Scenario

# A first look waits this long at most for the liveliness tokens zenoh reports as history.
SETTLE = 1.0


class SwarmUnreachableError(RuntimeError):
    """Nothing of the swarm answered: no token, no reply."""


def _status(interval: float) -> Text:
    return Text(
        f"updated {time.strftime('%H:%M:%S')}, every {interval:g} s; Ctrl-C to stop", style="dim"
    )


async def _next(
    bus: Bus,
    keys: Keys,
    scenario: Scenario,
    presence: Presence,
    timeout: float,  # noqa: ASYNC109 - every query's own bound
    interval: float,
    stop: asyncio.Event,
) -> Snapshot | None:
    """The next snapshot, `interval` seconds on; None once `stop` is set."""
    with contextlib.suppress(TimeoutError):
        await asyncio.wait_for(stop.wait(), interval)
    if stop.is_set():
        return None
    query = asyncio.create_task(take_snapshot(bus, keys, scenario, presence, timeout))
    stopped = asyncio.create_task(stop.wait())
    await asyncio.wait([query, stopped], return_when=asyncio.FIRST_COMPLETED)
    stopped.cancel()
    if not query.done():
        query.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await query
        return None
    return query.result()


async def watch_swarm(
    config: BusConfig,
    given: Given,
    swarm: str,
    *,
    interval: float,
    timeout: float,  # noqa: ASYNC109 - every query's own bound
    once: bool,
    as_json: bool,
    stop: asyncio.Event,
    console: Console | None = None,
) -> int:
    """Show the swarm until `stop` (or once); raises SwarmUnreachableError if nothing answers,
    ScenarioMismatchError if the scenario `given` is not the swarm's."""
    keys = Keys(swarm)
    out = console or Console()
    async with await Bus.open(config) as bus:
        scenario = settle(given, await swarm_scenario(bus, keys, timeout), swarm)
        presence = Presence(bus, keys)
        snap = await take_snapshot(
            bus, keys, scenario, presence, timeout, settle=min(timeout, SETTLE)
        )
        if not snap.answered:
            where = ", ".join(config.connect) or "the zenoh network"
            raise SwarmUnreachableError(
                f"no part of swarm {swarm!r} answered within {timeout:g} s on {where} "
                "(is it running, with this --swarm name?)"
            )
        if once:
            if as_json:
                typer.echo(json.dumps(snap.to_json(), allow_nan=False))
            else:
                out.print(fitted(render(snap), out))
            return EXIT_OK
        if as_json or not out.is_terminal:
            current: Snapshot | None = snap
            while current is not None:
                if as_json:
                    typer.echo(json.dumps(current.to_json(), allow_nan=False))
                else:
                    out.print(fitted(render(current), out))
                current = await _next(bus, keys, scenario, presence, timeout, interval, stop)
            return EXIT_OK
        with Live(
            Group(fitted(render(snap), out), _status(interval)), console=out, auto_refresh=False
        ) as live:
            while True:
                nxt = await _next(bus, keys, scenario, presence, timeout, interval, stop)
                if nxt is None:
                    return EXIT_OK
                live.update(Group(fitted(render(nxt), out), _status(interval)), refresh=True)


Interval = Annotated[float, typer.Option("--interval", help="Seconds between refreshes.")]
Timeout = Annotated[
    float, typer.Option("--timeout", help="Seconds each query waits for its answers.")
]
Once = Annotated[bool, typer.Option("--once", help="Print one table and exit.")]
AsJson = Annotated[
    bool, typer.Option("--json", help="JSON instead of a table (one line per refresh).")
]


@connection_options()
@attach_scenario_options
def watch(
    conn: Connection,
    given: Given,
    interval: Interval = 1.0,
    timeout: Timeout = 2.0,
    once: Once = False,
    as_json: AsJson = False,
) -> None:
    """Watch a running swarm: per sensor its tick, neighbours, map error, frames, drops."""
    if not interval > 0:
        raise fail(f"--interval {interval:g}: must be a positive number of seconds")
    if not timeout > 0:
        raise fail(f"--timeout {timeout:g}: must be a positive number of seconds")
    name = conn.swarm_name
    conf = conn.bus()

    async def main(stop: asyncio.Event) -> int:
        return await watch_swarm(
            conf,
            given,
            name,
            interval=interval,
            timeout=timeout,
            once=once,
            as_json=as_json,
            stop=stop,
        )

    try:
        code = run_until_signal(main)
    except BusError as err:
        raise fail(f"cannot reach the swarm: {err}", EXIT_FAILED) from None
    except SwarmUnreachableError as err:
        raise fail(str(err), EXIT_FAILED) from None
    except ScenarioMismatchError as err:
        raise fail(str(err), EXIT_USAGE) from None
    raise typer.Exit(code)


def register(app: typer.Typer) -> None:
    app.command()(watch)
