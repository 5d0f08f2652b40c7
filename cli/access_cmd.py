"""`coopsense access`: the files that close a swarm to strangers (protocol.access).

    coopsense access --swarm lab --batch 0-9 --batch 10-19 --out lab-secrets

writes, readable by their owner only: `users.txt` (the usrpwd dictionary), `router.json5`
(the router's zenoh config: that dictionary and the ACL rules) and `credentials.txt` (each
part's user and password). Start the router with `-c lab-secrets/router.json5`, and every
part with `--user` and its password in COOPSENSE_PASSWORD.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Annotated

import typer

from cli.common import ScenarioFile, Seed, Swarm, fail, parse_ids, scenario_from, swarm_name
from protocol.access import ADMIN, BROKER, AccessPlan, acl, write_users


def _private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as out:
        out.write(text)


def register(app: typer.Typer) -> None:
    @app.command()
    def access(
        batch: Annotated[
            list[str], typer.Option("--batch", help="The ids one sensor process runs (repeat).")
        ],
        out: Annotated[Path, typer.Option("--out", help="Folder for the files.")],
        swarm: Swarm = "default",
        scenario: ScenarioFile = None,
        seed: Seed = None,
    ) -> None:
        """Write the users, passwords and ACL rules that close a swarm to strangers."""
        sc = scenario_from(scenario, seed)
        name = swarm_name(swarm)
        batches = [parse_ids(b, sc.sensors.count) for b in batch]
        every = [i for b in batches for i in b]
        if len(every) != len(set(every)):
            raise fail("--batch: a sensor is in two batches")
        missing = sorted(set(range(sc.sensors.count)) - set(every))
        if missing:
            raise fail(f"--batch: no batch runs sensors {missing[:10]}")
        if out.exists() and not out.is_dir():
            raise fail(f"--out {out}: not a folder")
        plan = AccessPlan.create(name, batches)
        out.mkdir(parents=True, exist_ok=True)
        users = write_users(plan, out / "users.txt")
        router = {
            "transport": {"auth": {"usrpwd": {"dictionary_file": str(users.resolve())}}},
            "access_control": acl(plan),
        }
        _private(out / "router.json5", json.dumps(router, indent=2) + "\n")
        lines = [
            f"{ADMIN}  {plan.passwords[ADMIN]}  coopsense watch / map / fault / stop",
            f"{BROKER}  {plan.passwords[BROKER]}  coopsense world",
            *(
                f"{user}  {plan.passwords[user]}  coopsense agents --ids {spec}"
                for user, spec in zip(plan.batches, batch, strict=True)
            ),
        ]
        _private(out / "credentials.txt", "\n".join(lines) + "\n")
        typer.echo(f"wrote {out}/users.txt, router.json5 and credentials.txt", err=True)
