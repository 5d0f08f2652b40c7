"""The `coopsense` command line: one typer application, one module per command group.

The command modules are imported only when their command runs (or prints its own help):
they import numpy, zenoh, pydantic and matplotlib, about two seconds on a small machine, which
`coopsense --help` must not wait for. So the command list and each command's one-line help
live in `COMMANDS`; a test holds them equal to the commands' own docstrings.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import importlib
import logging
import os
import sys
import traceback
from collections.abc import Sequence
from typing import TYPE_CHECKING, Annotated, Any

import typer
from typer import Abort

# typer 0.2x carries its own click (typer._click): its usage errors are of these classes
from typer._click.exceptions import ClickException, NoArgsIsHelpError
from typer.core import TyperCommand, TyperGroup

if TYPE_CHECKING:  # typer's own copy of click, for the types its groups are declared with
    from typer._click import Command, Context

# name -> (the module whose `register(app)` declares it, its one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "run": (
        "coopsense.cli.commands.run",
        "Run the mission over Zenoh: router, world, radio, fusion centre and sensors.",
    ),
    "reproduce": (
        "coopsense.cli.commands.reproduce",
        "Regenerate the paper's figures 4-9 from the reference simulation.",
    ),
    "sweep": (
        "coopsense.cli.commands.sweep",
        "Run the reference over a grid of scenario values and seeds, in parallel.",
    ),
    "router": (
        "coopsense.cli.commands.parts",
        "Run a Zenoh router (multicast scouting off) until interrupted.",
    ),
    "world": (
        "coopsense.cli.commands.parts",
        "Run the world, the radio and the fusion centre (or some of them).",
    ),
    "agents": ("coopsense.cli.commands.parts", "Run a batch of sensor actors in this process."),
    "bench": (
        "coopsense.cli.commands.bench",
        "Measure the reference simulation, the emulators, the per-frame codec, the bus.",
    ),
    "watch": (
        "coopsense.cli.commands.watch",
        "Watch a running swarm: per sensor its tick, neighbours, map error, frames, drops.",
    ),
    "map": (
        "coopsense.cli.commands.map",
        "Fetch one sensor's map from a running swarm and write it as PNG or JSON.",
    ),
    "view": (
        "coopsense.cli.commands.view",
        "Serve a running swarm to Foxglove, live: sensors, links, leader, maps, counters.",
    ),
    "fault": ("coopsense.cli.commands.fault", "Inject a fault into a running swarm."),
    "replay": (
        "coopsense.cli.commands.recordings",
        "Rebuild a recorded mission's summary, metrics.json, figures and GIF, without a swarm.",
    ),
    "inspect": (
        "coopsense.cli.commands.recordings",
        "Print what a recording holds: channels, schemas, message counts, time span, ticks.",
    ),
    "reliability": (
        "coopsense.cli.commands.reliability",
        "Inject faults into small emulated missions and write the reliability report.",
    ),
    "access": (
        "coopsense.cli.commands.access",
        "Write the users, passwords and ACL rules that close a swarm to strangers.",
    ),
}


def load_command(name: str) -> Command:
    """The real command `name`, its module imported and registered on an app of its own."""
    module, _ = COMMANDS[name]
    holder = typer.Typer()
    importlib.import_module(module).register(holder)
    group = typer.main.get_group(holder)
    return group.commands[name]


class LazyGroup(TyperGroup):
    """The root group: lists every command from `COMMANDS`, imports one only to run it."""

    def list_commands(self, ctx: Context) -> list[str]:  # noqa: ARG002 - click's signature
        return list(COMMANDS)

    def get_command(self, ctx: Context, cmd_name: str) -> Command | None:  # noqa: ARG002
        if cmd_name in self.commands:
            return self.commands[cmd_name]
        if cmd_name not in COMMANDS:
            return None
        # the listing only needs the name and the help; resolve_command loads the real one
        return TyperCommand(cmd_name, help=COMMANDS[cmd_name][1])

    def main(
        self,
        args: Sequence[str] | None = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        windows_expand_args: bool = True,
        **extra: Any,
    ) -> Any:
        """As click's, but a usage error is one line in our own style (`coopsense: ...`, as
        every other error), not a box."""
        run = functools.partial(super().main, args, prog_name, complete_var)
        if not standalone_mode:
            return run(standalone_mode=False, windows_expand_args=windows_expand_args, **extra)
        try:
            code = run(standalone_mode=False, windows_expand_args=windows_expand_args, **extra)
        except NoArgsIsHelpError as err:
            err.show()
            sys.exit(err.exit_code)
        except ClickException as err:
            said = " ".join(err.format_message().split())  # click lists choices one per line
            typer.echo(f"coopsense: {said}", err=True)
            sys.exit(err.exit_code)
        except Abort:
            typer.echo("coopsense: aborted", err=True)
            sys.exit(1)
        sys.exit(code if isinstance(code, int) else 0)

    def resolve_command(
        self, ctx: Context, args: list[str]
    ) -> tuple[str | None, Command | None, list[str]]:
        if args and args[0] in COMMANDS and args[0] not in self.commands:
            self.commands[args[0]] = load_command(args[0])
        return super().resolve_command(ctx, args)


app = typer.Typer(
    name="coopsense",
    cls=LazyGroup,
    help="Cooperative sensing by a mobile sensor swarm over Eclipse Zenoh (La & Sheng).",
    no_args_is_help=True,
    add_completion=False,
)


@app.callback()
def _root(
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Log at INFO level.")] = False,
) -> None:
    """Cooperative sensing by a mobile sensor swarm over Eclipse Zenoh (La & Sheng)."""
    handler = logging.StreamHandler()
    handler.setFormatter(LogLines(verbose=verbose))
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, handlers=[handler])


class LogLines(logging.Formatter):
    """How a part's log reads: a notice with its time and the part that gives it; an error
    (a part that failed, say) as every error of ours is, one line `coopsense: ...`, with its
    traceback (a bug's, not a failure its message explains) only when `verbose` (-v)."""

    def __init__(self, *, verbose: bool) -> None:
        super().__init__("%(asctime)s %(name)s %(levelname)s %(message)s")
        self.verbose = verbose

    def format(self, record: logging.LogRecord) -> str:
        if record.levelno < logging.ERROR:
            return super().format(record)
        line = "coopsense: " + " ".join(record.getMessage().split())
        if record.exc_info and self.verbose:
            return f"{line}\n{self.formatException(record.exc_info)}"
        return f"{line} (coopsense -v ... shows its traceback)" if record.exc_info else line


def main() -> None:
    """Console-script entry point. The process leaves by `os._exit` once its exit handlers
    have run (every zenoh session closed, `protocol.bus`) and its output is flushed, with
    the exit code the command chose: the interpreter's finalization stops the threads still
    alive mid-call, and a zenoh thread stopped so aborts the process (SIGABRT, "FATAL:
    exception not rethrown") after its work was done. Nothing is left for finalization but
    freeing memory."""
    code = 0
    try:
        app()
    except SystemExit as exc:
        code = _exit_code(exc.code)
    except KeyboardInterrupt:
        code = 130
    except Exception:  # noqa: BLE001 - printed as the interpreter would, with its exit code
        traceback.print_exc()
        code = 1
    _leave(code)


def _exit_code(code: object) -> int:
    """SystemExit's code as the interpreter takes it: None is 0; a message goes to stderr,
    and is 1."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    print(code, file=sys.stderr)
    return 1


def _leave(code: int) -> None:
    # the interpreter's own exit handlers, run now: the sessions' close, logging's shutdown
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):  # a closed pipe: nothing more can be said
            stream.flush()
    os._exit(code)
