"""The connection options, declared once for every command that joins a swarm.

They follow zenoh-python's examples (`examples/common`): -e/--connect, -l/--listen, -m/--mode,
-c/--config for a zenoh JSON5 file and --cfg KEY=VALUE overrides on top of it (or KEY:VALUE,
as those examples write them); then --user and --password for usrpwd authentication, and
--swarm, the name that keeps swarms on one router apart. A command takes them by decorating
itself with `connection_options(...)` and declaring one parameter `conn: Connection`: the
options appear in its --help after its own, and reach it checked (zenoh's own checks too: an
unknown --cfg key is one line naming it) and gathered. Adding an option is one edit: one entry
of `_OPTIONS` and one field of `Connection`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import typer
from pydantic import ValidationError

from coopsense.cli.commands.common import fail
from coopsense.cli.commands.gathered import Command, gathered, option
from coopsense.protocol.bus import BusConfig, ZenohConfigError
from coopsense.protocol.keys import DEFAULT_SWARM, KeyError_, check_swarm

SessionMode = Literal["peer", "client", "router"]


@dataclass(frozen=True)
class Connection:
    """Where and how a command joins the swarm, as given on its command line."""

    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=list)
    mode: SessionMode = "client"
    config: Path | None = None
    cfg: list[str] = field(default_factory=list)
    user: str | None = None
    password: str | None = None
    swarm: str = DEFAULT_SWARM

    def bus(self, **changes: Any) -> BusConfig:
        """The session's configuration (with `changes` to its fields, e.g. a default listen
        endpoint), checked: a bad value exits 2 naming the option as the user typed it."""
        fields = {
            "mode": self.mode,
            "connect": self.connect,
            "listen": self.listen,
            "config_file": self.config,
            "overrides": self.cfg,
            "user": self.user,
            "password": self.password,
        }
        try:
            config = BusConfig(**(fields | changes))
            config.to_zenoh()  # what only zenoh checks: an unknown --cfg key, a file it cannot read
        except ValidationError as err:
            first = err.errors()[0]
            flag = _FLAGS.get(str(first["loc"][0]) if first["loc"] else "", "--cfg")
            raise fail(f"{flag}: {first['msg'].removeprefix('Value error, ')}") from None
        except ZenohConfigError as err:
            raise fail(f"{_FLAGS.get(err.field, '--cfg')} {err}") from None
        return config

    @property
    def swarm_name(self) -> str:
        """The --swarm name, checked (exit 2 naming it when it cannot be a key prefix)."""
        try:
            return check_swarm(self.swarm)
        except KeyError_ as err:
            raise fail(str(err)) from None


# the option each BusConfig field comes from, for errors in the user's words
_FLAGS = {
    "mode": "-m/--mode",
    "connect": "-e/--connect",
    "listen": "-l/--listen",
    "config_file": "-c/--config",
    "overrides": "--cfg",
    "user": "--user",
    "password": "--password",
}


_OPTIONS = (
    option(
        "connect",
        Annotated[
            list[str] | None,
            typer.Option(
                "-e", "--connect", help="Zenoh endpoint to connect to, e.g. tcp/10.0.0.1:7447."
            ),
        ],
        None,
    ),
    option(
        "listen",
        Annotated[
            list[str] | None,
            typer.Option(
                "-l", "--listen", help="Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447."
            ),
        ],
        None,
    ),
    option(
        "mode",
        Annotated[SessionMode, typer.Option("-m", "--mode", help="Zenoh session mode.")],
        "client",
    ),
    option(
        "config",
        Annotated[
            Path | None, typer.Option("-c", "--config", help="A zenoh JSON5 configuration file.")
        ],
        None,
    ),
    option(
        "cfg",
        Annotated[
            list[str] | None,
            typer.Option(
                "--cfg",
                help="Zenoh config override KEY=JSON5VALUE (or KEY:JSON5VALUE), after --config.",
            ),
        ],
        None,
    ),
    option(
        "user",
        Annotated[str | None, typer.Option("--user", help="Zenoh user name (usrpwd auth).")],
        None,
    ),
    option(
        "password",
        Annotated[
            str | None,
            typer.Option("--password", envvar="COOPSENSE_PASSWORD", help="Zenoh password."),
        ],
        None,
    ),
    option(
        "swarm",
        Annotated[str, typer.Option("--swarm", help="Name of the swarm (its key prefix).")],
        DEFAULT_SWARM,
    ),
)
ALL = tuple(p.name for p in _OPTIONS)


def connection_options(*, only: tuple[str, ...] = ALL) -> Callable[[Command], Command]:
    """Give a command the connection options `only` (all by default), gathered into its
    `conn: Connection` parameter; the options it does not take keep their defaults."""
    unknown = set(only) - set(ALL)
    if unknown:
        raise ValueError(f"no connection option {sorted(unknown)}")

    def connection(**given: Any) -> Connection:
        for many in ("connect", "listen", "cfg"):
            if many in given:
                given[many] = given[many] or []
        return Connection(**given)

    return gathered("conn", [p for p in _OPTIONS if p.name in only], connection)
