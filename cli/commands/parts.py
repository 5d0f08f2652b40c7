"""`coopsense router`, `coopsense world`, `coopsense agents`: the parts, started by hand.

Start a router, then the world (with the radio and the fusion centre) and batches of sensors,
on one machine or many; all of them must be given the same scenario and swarm name.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Annotated

import typer

from coopsense.agents.host import ClaimRefusedError, run_sensors
from coopsense.broker_sim.host import BrokerRole, run_broker
from coopsense.broker_sim.lockstep import warm_up
from coopsense.cli.commands.common import (
    fail,
    mission_scenario_options,
    output_folder,
    parse_ids,
    run_until_signal,
)
from coopsense.cli.commands.connection import Connection, connection_options
from coopsense.cli.mission.frozen import start_again_after_a_freeze
from coopsense.cli.mission.notices import notices_beside
from coopsense.cli.mission.outputs import OutputWriter
from coopsense.protocol.bus import Bus, BusConfig, BusError, Router, free_tcp_endpoint
from coopsense.protocol.lifecycle import Part
from coopsense.protocol.scenario import Scenario

log = logging.getLogger("coopsense.world")


Role = Annotated[
    list[str] | None,
    typer.Option("--role", help="Which parts to run: world, radio, fusion (default all)."),
]
WorldOut = Annotated[
    Path | None,
    typer.Option(
        "--out",
        help="At the mission's end, write the summary, metrics.json, figures and "
        "maps.npz here, as `coopsense run` does (needs the world role).",
    ),
]
Record = Annotated[
    Path | None,
    typer.Option(
        "--record",
        help="Record the mission into this .mcap file (what is sent, the radio's decisions, "
        "the parts' replies at the end): `coopsense replay` and Foxglove read it (needs the "
        "world role).",
    ),
]
Ids = Annotated[str, typer.Option("--ids", help="Sensor ids to run, e.g. 0-9,12.")]
CheckpointDir = Annotated[
    Path | None,
    typer.Option(
        "--checkpoint-dir",
        help="Where the sensors' checkpoints go (default: coopsense-SWARM-checkpoints "
        "in the temporary folder).",
    ),
]


@connection_options(only=("connect", "listen", "config", "cfg"))
def router(
    conn: Connection,
) -> None:
    """Run a Zenoh router (multicast scouting off) until interrupted.

    With -e/--connect it joins other routers (one per site, say), which then route among
    themselves; each part connects to its own site's router.
    """
    conf = conn.bus(mode="router", listen=conn.listen or [free_tcp_endpoint()])
    try:
        node = Router(conf)
    except BusError as err:
        raise fail(f"cannot start the router: {err}", 1) from None
    towards = f", connecting to {', '.join(conf.connect)}" if conf.connect else ""
    typer.echo(f"router listening on {', '.join(conf.listen)}{towards}", err=True)

    async def wait(stop: asyncio.Event) -> int:
        await stop.wait()
        return 0

    try:
        code = run_until_signal(wait)
    finally:
        node.close()
    raise typer.Exit(code)


@connection_options()
@mission_scenario_options
def world(
    conn: Connection,
    sc: Scenario,
    role: Role = None,
    out: WorldOut = None,
    record: Record = None,
) -> None:
    """Run the world, the radio and the fusion centre (or some of them)."""
    started = time.monotonic()
    roles = role or ["world", "radio", "fusion"]
    unknown = sorted(set(roles) - {"world", "radio", "fusion"})
    if unknown:
        raise fail(f"--role {unknown[0]!r}: choose world, radio or fusion")
    if out is not None and "world" not in roles:
        raise fail(f"--out {out}: only the process with the world role knows the mission's end")
    if out is not None:
        output_folder(out)
    if record is not None and "world" not in roles:
        raise fail(f"--record {record}: only the process with the world role records")
    if record is not None:
        # mcap and foxglove load only for a recording: every other command starts without them
        from coopsense.cli.mission.recording import recorder_beside, recording_path  # noqa: PLC0415

        if (why := recording_path(record)) is not None:
            raise fail(f"--record {record}: {why}")
    conf = conn.bus()
    chosen: list[BrokerRole] = [r for r in ("world", "radio", "fusion") if r in roles]
    name = conn.swarm_name
    beside: list[Callable[[Bus, Sequence[Part]], Part]] = []
    if "world" in roles:  # what the mission does, on stderr: a world by hand may have no --out
        beside.append(notices_beside(name, lambda line: typer.echo(f"coopsense: {line}", err=True)))
    if out is not None:
        beside.append(lambda bus, _: OutputWriter(bus, sc, name, out, started))
    if record is not None:
        beside.append(recorder_beside(sc, name, record.absolute()))
    _warm_up(sc)
    raise typer.Exit(_serve(lambda stop: run_broker(conf, sc, name, chosen, stop, beside)))


@connection_options()
@mission_scenario_options
def agents(
    conn: Connection,
    sc: Scenario,
    ids: Ids,
    checkpoint_dir: CheckpointDir = None,
) -> None:
    """Run a batch of sensor actors in this process."""
    chosen = parse_ids(ids, sc.sensors.count)
    conf = conn.bus()
    name = conn.swarm_name

    async def main(stop: asyncio.Event) -> int:
        frozen = asyncio.create_task(start_again_after_a_freeze(sc.emulator.lease))
        try:
            return await run_sensors(conf, sc, name, chosen, stop, checkpoint_dir)
        finally:
            frozen.cancel()

    _warm_up(sc)
    try:
        code = _serve(main)
    except ClaimRefusedError as err:
        raise fail(f"--ids {ids}: {err}") from None
    raise typer.Exit(code)


def register(app: typer.Typer) -> None:
    for command in (router, world, agents):
        app.command()(command)


def _warm_up(sc: Scenario) -> None:
    """Real time: the first calls paid before the part goes live (`lockstep.warm_up`), not
    in the mission's first tick. A warm-up that fails costs only that: the part runs."""
    if sc.emulator.timing != "realtime":
        return
    try:
        warm_up(sc)
    except Exception as err:  # noqa: BLE001 - said, and the part goes on without it
        log.warning("no warm-up before real time (%s): the first tick may overrun", err)


def _serve(main: object) -> int:
    try:
        return run_until_signal(main)  # type: ignore[arg-type]
    except BusError as err:
        typer.echo(f"coopsense: cannot reach the swarm: {err}", err=True)
        return 1


__all__ = ["BusConfig", "register"]
