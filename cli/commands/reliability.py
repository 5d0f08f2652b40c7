"""`coopsense reliability`: run the fault-injection checks and write docs/RELIABILITY.md."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from coopsense.cli.commands.common import fail
from coopsense.cli.reliability.checks import ALL, Check, write_report

Out = Annotated[Path, typer.Option("--out", help="Where the report goes.")]
Only = Annotated[
    list[str] | None,
    typer.Option("--only", help=f"Run only these checks: {', '.join(ALL)}."),
]


def reliability(
    out: Out = Path("docs/RELIABILITY.md"),
    only: Only = None,
) -> None:
    """Inject faults into small emulated missions and write the reliability report."""
    names = only or list(ALL)
    unknown = [n for n in names if n not in ALL]
    if unknown:
        raise fail(f"--only {unknown[0]!r}: choose from {', '.join(ALL)}")

    def show(c: Check) -> None:
        typer.echo(f"{'pass' if c.passed else 'FAIL':4}  {c.name}: {c.measured}")

    checks = write_report(names, out, show)
    typer.echo(f"report written to {out}", err=True)
    raise typer.Exit(0 if all(c.passed for c in checks) else 1)


def register(app: typer.Typer) -> None:
    app.command()(reliability)
