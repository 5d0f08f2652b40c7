"""`coopsense fault KIND`: inject a fault into a running swarm (admin/fault).

    coopsense fault kill --sensors 3,4          crash-stop (the process running them applies it)
    coopsense fault restart --sensors 3         back as a new incarnation, checkpoint restored
    coopsense fault pause --sensors 3 --seconds 6
    coopsense fault loss --loss-model bernoulli --loss 0.5
    coopsense fault latency --latency-ms 50 --jitter-ms 40
    coopsense fault partition --group 0-9 --group 10-19
    coopsense fault heal

The fault is checked here against the swarm's scenario, which its world says (sensor ids, the
loss model), before it is sent, so a bad one is refused with exit 2 and nothing reaches the
swarm: a sensor it does not have is named, with the sensors it has. The parts that apply
it answer (the world always, the radio for loss, latency, partition and heal, a sensor batch
for its own sensors), each saying what it does and from which tick, or why it refuses; the
command prints one line per answer and exits 1 when no part of the swarm answers or every one
refuses. The world logs each fault it takes in the mission's history (metrics.json).
"""

from __future__ import annotations

import asyncio
import secrets
from collections.abc import Callable
from typing import Annotated, Literal

import typer

from coopsense.cli.commands.common import (
    attach_scenario_options,
    fail,
    parse_ids,
)
from coopsense.cli.commands.connection import Connection, connection_options
from coopsense.cli.mission.attach import Given, ScenarioMismatchError, has_sensors
from coopsense.cli.mission.inject import ANSWER_WITHIN, build_and_send, build_fault
from coopsense.protocol.bus import BusError
from coopsense.protocol.keys import Keys
from coopsense.protocol.messages import Fault, FaultKind
from coopsense.protocol.scenario import Scenario

Kind = Annotated[FaultKind, typer.Argument(help="The fault to inject.")]
Sensors = Annotated[
    str | None, typer.Option("--sensors", help="kill/restart/pause: ids, e.g. 0-3,7.")
]
Seconds = Annotated[float | None, typer.Option("--seconds", help="pause: how long.")]
LossModel = Annotated[
    Literal["none", "bernoulli", "distance", "gilbert_elliott"] | None,
    typer.Option("--loss-model", help="loss: the model."),
]
LossP = Annotated[float | None, typer.Option("--loss", help="loss: its probability p.")]
LatencyMs = Annotated[float | None, typer.Option("--latency-ms", help="latency: delay (ms).")]
JitterMs = Annotated[
    float | None, typer.Option("--jitter-ms", help="latency: +- on the delay (ms).")
]
Group = Annotated[
    list[str] | None,
    typer.Option("--group", help="partition: one group of ids (give two or more)."),
]


_ANY_ID = 2**31 - 1  # ids are read before the swarm says how many sensors it has


@connection_options()
@attach_scenario_options
def fault(
    conn: Connection,
    given: Given,
    kind: Kind,
    sensors: Sensors = None,
    seconds: Seconds = None,
    loss_model: LossModel = None,
    loss_p: LossP = None,
    latency_ms: LatencyMs = None,
    jitter_ms: JitterMs = None,
    group: Group = None,
) -> None:
    """Inject a fault into a running swarm."""
    if kind == "pause" and (seconds is None or seconds <= 0):
        given_s = "is missing" if seconds is None else f"{seconds:g} is not above 0"
        raise fail(f"--seconds {given_s}: a pause freezes its sensors for that long (> 0 s)")
    # read (and refused when malformed) before connecting; checked against the swarm after
    named = [("--sensors", sensors, parse_ids(sensors, _ANY_ID, "--sensors"))] if sensors else []
    named += [("--group", g, parse_ids(g, _ANY_ID, "--group")) for g in group or []]
    loss = None
    if kind == "loss":
        p_given = {"p": loss_p} if loss_p is not None else {}
        loss = {"model": loss_model or "bernoulli", **p_given}
    name = conn.swarm_name

    def build(sc: Scenario) -> Fault:
        n = sc.sensors.count
        for flag, typed, ids in named:
            if missing := [i for i in ids if i >= n]:
                raise fail(
                    f"{flag} {typed}: swarm {name} has no sensor {missing[0]}; "
                    f"it has {has_sensors(sc)}"
                )
        try:
            return build_fault(
                kind,
                n,
                sensors=named[0][2] if sensors else None,
                seconds=seconds,
                loss=loss,
                latency_ms=latency_ms,
                jitter_ms=jitter_ms,
                groups=[ids for flag, _, ids in named if flag == "--group"] or None,
            )
        except ValueError as err:
            raise fail(f"bad fault: {err}") from None

    _inject(conn, given, build)


def _inject(conn: Connection, given: Given, build: Callable[[Scenario], Fault]) -> None:
    """Build the fault for the swarm's scenario, send it (under an ident of its own) and print
    every part's answer; exit 1 when the swarm cannot be reached, no part answers or every one
    refuses."""
    conf = conn.bus()
    keys = Keys(conn.swarm_name)

    def with_ident(sc: Scenario) -> Fault:
        return build(sc).model_copy(update={"ident": secrets.token_hex(8)})

    try:
        acks = asyncio.run(build_and_send(conf, keys, given, with_ident))
    except BusError as err:
        raise fail(f"cannot reach the swarm: {err}", 1) from None
    except ScenarioMismatchError as err:
        raise fail(str(err)) from None
    if not acks:
        raise fail(
            f"no part of swarm {conn.swarm_name} answered within {ANSWER_WITHIN:g} s on "
            f"{conf.where} (is it running, with this --swarm name?)",
            1,
        )
    for ack in acks:
        said = ack.detail if ack.taken else f"refused: {ack.detail}"
        typer.echo(f"{ack.part}: {said}")
    if not any(ack.taken for ack in acks):
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command()(fault)
