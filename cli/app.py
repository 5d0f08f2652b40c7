"""The `coopsense` command line: one typer application, one module per command group."""

from __future__ import annotations

import logging
from typing import Annotated

import typer

from cli import (
    access_cmd,
    bench,
    fault,
    map_fetch,
    parts,
    reliability_cmd,
    reproduce,
    run,
    watch,
)

app = typer.Typer(
    name="coopsense",
    help="Cooperative sensing by a mobile sensor swarm over Eclipse Zenoh (La & Sheng).",
    no_args_is_help=True,
    add_completion=False,
)


@app.callback()
def _root(
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Log at INFO level.")] = False,
) -> None:
    """Cooperative sensing by a mobile sensor swarm over Eclipse Zenoh (La & Sheng)."""
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )


run.register(app)
reproduce.register(app)
parts.register(app)
bench.register(app)
watch.register(app)
map_fetch.register(app)
fault.register(app)
reliability_cmd.register(app)
access_cmd.register(app)


def main() -> None:
    """Console-script entry point."""
    app()
