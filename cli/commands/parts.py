"""`coopsense router`, `coopsense world`, `coopsense agents`: the parts, started by hand.

Start a router, then the world (with the radio and the fusion centre) and batches of sensors,
on one machine or many; all of them must be given the same scenario and swarm name.
"""

from __future__ import annotations

import asyncio
import logging
import time
from pathlib import Path
from typing import Annotated

import typer

from coopsense.agents.host import ClaimRefusedError, run_sensors
from coopsense.broker_sim.host import BrokerRole, run_broker
from coopsense.cli.commands.common import (
    Cfg,
    Connect,
    Listen,
    Mode,
    Password,
    ScenarioFile,
    Seed,
    Swarm,
    User,
    ZenohConfig,
    bus_config,
    fail,
    parse_ids,
    run_until_signal,
    scenario_from,
    swarm_name,
)
from coopsense.cli.mission.outputs import OutputWriter
from coopsense.protocol.bus import BusConfig, BusError, Router, free_tcp_endpoint
from coopsense.protocol.keys import DEFAULT_SWARM

log = logging.getLogger("coopsense.world")


def register(app: typer.Typer) -> None:
    @app.command()
    def router(
        listen: Listen = None,
        config: ZenohConfig = None,
        cfg: Cfg = None,
    ) -> None:
        """Run a Zenoh router (multicast scouting off) until interrupted."""
        conf = bus_config("router", None, listen or [free_tcp_endpoint()], config, cfg)
        try:
            node = Router(conf)
        except BusError as err:
            raise fail(f"cannot start the router: {err}", 1) from None
        typer.echo(f"router listening on {', '.join(conf.listen)}", err=True)

        async def wait(stop: asyncio.Event) -> int:
            await stop.wait()
            return 0

        try:
            code = run_until_signal(wait)
        finally:
            node.close()
        raise typer.Exit(code)

    @app.command()
    def world(
        connect: Connect = None,
        listen: Listen = None,
        mode: Mode = "client",
        config: ZenohConfig = None,
        cfg: Cfg = None,
        user: User = None,
        password: Password = None,
        scenario: ScenarioFile = None,
        seed: Seed = None,
        swarm: Swarm = DEFAULT_SWARM,
        role: Annotated[
            list[str] | None,
            typer.Option("--role", help="Which parts to run: world, radio, fusion (default all)."),
        ] = None,
        out: Annotated[
            Path | None,
            typer.Option(
                "--out",
                help="At the mission's end, write the summary, metrics.json, figures and "
                "maps.npz here, as `coopsense run` does (needs the world role).",
            ),
        ] = None,
    ) -> None:
        """Run the world, the radio and the fusion centre (or some of them)."""
        started = time.monotonic()
        sc = scenario_from(scenario, seed)
        roles = role or ["world", "radio", "fusion"]
        unknown = sorted(set(roles) - {"world", "radio", "fusion"})
        if unknown:
            raise fail(f"--role {unknown[0]!r}: choose world, radio or fusion")
        if out is not None and "world" not in roles:
            raise fail(f"--out {out}: only the process with the world role knows the mission's end")
        conf = bus_config(mode, connect, listen, config, cfg, user, password)
        chosen: list[BrokerRole] = [r for r in ("world", "radio", "fusion") if r in roles]
        name = swarm_name(swarm)
        beside = [] if out is None else [lambda bus: OutputWriter(bus, sc, name, out, started)]
        raise typer.Exit(_serve(lambda stop: run_broker(conf, sc, name, chosen, stop, beside)))

    @app.command()
    def agents(
        ids: Annotated[str, typer.Option("--ids", help="Sensor ids to run, e.g. 0-9,12.")],
        connect: Connect = None,
        listen: Listen = None,
        mode: Mode = "client",
        config: ZenohConfig = None,
        cfg: Cfg = None,
        user: User = None,
        password: Password = None,
        scenario: ScenarioFile = None,
        seed: Seed = None,
        swarm: Swarm = DEFAULT_SWARM,
        checkpoint_dir: Annotated[
            Path | None,
            typer.Option(
                "--checkpoint-dir",
                help="Where the sensors' checkpoints go (default: coopsense-SWARM-checkpoints "
                "in the temporary folder).",
            ),
        ] = None,
    ) -> None:
        """Run a batch of sensor actors in this process."""
        sc = scenario_from(scenario, seed)
        chosen = parse_ids(ids, sc.sensors.count)
        conf = bus_config(mode, connect, listen, config, cfg, user, password)
        name = swarm_name(swarm)
        try:
            code = _serve(lambda stop: run_sensors(conf, sc, name, chosen, stop, checkpoint_dir))
        except ClaimRefusedError as err:
            raise fail(f"--ids {ids}: {err}") from None
        raise typer.Exit(code)


def _serve(main: object) -> int:
    try:
        return run_until_signal(main)  # type: ignore[arg-type]
    except BusError as err:
        typer.echo(f"coopsense: cannot reach the swarm: {err}", err=True)
        return 1


__all__ = ["BusConfig", "register"]
