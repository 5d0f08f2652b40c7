"""The `coopsense` command line: one typer application, one module per command group."""

from __future__ import annotations

import typer

from cli import reproduce

app = typer.Typer(
    name="coopsense",
    help="Cooperative sensing by a mobile sensor swarm over Eclipse Zenoh (La & Sheng).",
    no_args_is_help=True,
    add_completion=False,
)
reproduce.register(app)


def main() -> None:
    """Console-script entry point."""
    app()
