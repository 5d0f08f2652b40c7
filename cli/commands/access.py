"""`coopsense access`: the files that close a swarm to strangers (protocol.access).

    coopsense access --swarm lab --batch 0-9 --batch 10-19 --out lab-secrets

writes, readable by their owner only: `users.txt` (the usrpwd dictionary), `router.json5`
(the router's zenoh config: that dictionary and the ACL rules) and `credentials.txt` (each
part's user and password). Start the router with `-c lab-secrets/router.json5`, and every
part with `--user` and its password in COOPSENSE_PASSWORD. With `--tls-host` the router also
encrypts: it listens on tls/ endpoints with a certificate signed by a new authority, and the parts
take `-c lab-secrets/client.json5`, which makes them trust that authority only.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from coopsense.cli.commands.common import (
    fail,
    output_folder,
    parse_ids,
    scenario_options,
)
from coopsense.cli.commands.connection import Connection, connection_options
from coopsense.cli.mission.secrets import TlsError, make_tls, write_private, write_users
from coopsense.protocol.access import ADMIN, BROKER, AccessPlan, acl
from coopsense.protocol.scenario import Scenario

Batch = Annotated[
    list[str], typer.Option("--batch", help="The ids one sensor process runs (repeat).")
]
Out = Annotated[Path, typer.Option("--out", help="Folder for the files.")]
TlsHost = Annotated[
    list[str] | None,
    typer.Option(
        "--tls-host",
        help="Encrypt too: a name or address the router is reached at (repeat); makes a "
        "certificate authority and the router's certificate (needs openssl).",
    ),
]


@connection_options(only=("swarm",))
@scenario_options
def access(
    conn: Connection,
    sc: Scenario,
    batch: Batch,
    out: Out,
    tls_host: TlsHost = None,
) -> None:
    """Write the users, passwords and ACL rules that close a swarm to strangers."""
    name = conn.swarm_name
    batches = _parse_batches(batch, sc.sensors.count)
    output_folder(out)
    plan = AccessPlan.create(name, batches)
    users = write_users(plan, out / "users.txt")
    transport: dict[str, Any] = {"auth": {"usrpwd": {"dictionary_file": str(users.resolve())}}}
    if tls_host:
        transport["link"] = _write_tls(out, tls_host)
    router = {"transport": transport, "access_control": acl(plan)}
    write_private(out / "router.json5", json.dumps(router, indent=2) + "\n")
    lines = [
        f"{ADMIN}  {plan.passwords[ADMIN]}  coopsense watch / map / fault / stop",
        f"{BROKER}  {plan.passwords[BROKER]}  coopsense world",
        *(
            f"{user}  {plan.passwords[user]}  coopsense agents --ids {spec}"
            for user, spec in zip(plan.batches, batch, strict=True)
        ),
    ]
    write_private(out / "credentials.txt", "\n".join(lines) + "\n")
    made = "users.txt, router.json5, credentials.txt" + (", client.json5, tls/" if tls_host else "")
    typer.echo(f"wrote {made} in {out}", err=True)


def _parse_batches(batch: list[str], n: int) -> list[list[int]]:
    """The --batch ids, each sensor of the n in exactly one batch (exit 2 otherwise)."""
    batches = [parse_ids(b, n, "--batch") for b in batch]
    every = [i for b in batches for i in b]
    if len(every) != len(set(every)):
        raise fail("--batch: a sensor is in two batches")
    missing = sorted(set(range(n)) - set(every))
    if missing:
        raise fail(f"--batch: no batch runs sensors {missing[:10]}")
    return batches


def _write_tls(out: Path, hosts: list[str]) -> dict[str, Any]:
    """Make the authority and the router's certificate for `hosts` in out/tls, write the
    parts' client.json5 (trust that authority only); the router's `transport.link` settings."""
    try:
        tls = make_tls(out / "tls", hosts)
    except TlsError as err:
        raise fail(str(err), 1) from None
    client = {"transport": {"link": {"tls": {"root_ca_certificate": str(tls.ca.resolve())}}}}
    write_private(out / "client.json5", json.dumps(client, indent=2) + "\n")
    return {
        "tls": {
            "listen_private_key": str(tls.key.resolve()),
            "listen_certificate": str(tls.cert.resolve()),
        }
    }


def register(app: typer.Typer) -> None:
    app.command()(access)
