"""`coopsense reliability`: run the fault-injection checks and write docs/RELIABILITY.md, or
(`--nemesis SECONDS --seed S`) a real-time mission under random faults, judged at its end."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, NoReturn

import typer

from coopsense.cli.commands.common import fail
from coopsense.cli.reliability.check import Check
from coopsense.cli.reliability.checks import ALL, append_row, write_report
from coopsense.cli.reliability.run_nemesis import run_nemesis, show

Out = Annotated[Path, typer.Option("--out", help="Where the report goes.")]
Only = Annotated[
    list[str] | None,
    typer.Option("--only", help=f"Run only these checks: {', '.join(ALL)}."),
]
_NEMESIS = (
    "Instead of the checks: run a real-time mission with random faults for this many seconds "
    "(then a final heal and quiet ticks) and judge it; exit 0 on pass, 1 on fail."
)
_SIGNALS = (
    "The nemesis also sends real signals to sensor workers (SIGSTOP, SIGKILL); the books are "
    "then not judged (the process takes them with it)."
)
NemesisSeconds = Annotated[float | None, typer.Option("--nemesis", help=_NEMESIS)]
Seed = Annotated[int, typer.Option("--seed", help="The nemesis's seed (its faults, the mission).")]
Signals = Annotated[bool, typer.Option("--signals", help=_SIGNALS)]
Runs = Annotated[
    int,
    typer.Option(
        "--runs", help="Run each check this many times; its row passes only if every run did."
    ),
]
Report = Annotated[
    bool,
    typer.Option("--report", help="Add the nemesis's row to the report (--out)."),
]


def reliability(
    out: Out = Path("docs/RELIABILITY.md"),
    only: Only = None,
    nemesis: NemesisSeconds = None,
    seed: Seed = 1,
    signals: Signals = False,
    report: Report = False,
    runs: Runs = 1,
) -> None:
    """Inject faults into small emulated missions and write the reliability report.

    Only the rows of the checks run are written again; the others, and the nemesis rows,
    stay."""
    if nemesis is not None:
        _nemesis(nemesis, seed, signals=signals, report=report, out=out, only=only, runs=runs)
    if report:
        raise fail("--report: only with --nemesis (the checks always write the report)")
    if signals:
        raise fail("--signals: only with --nemesis")
    if not 1 <= runs <= _MAX_RUNS:
        raise fail(f"--runs {runs}: give a number of runs from 1 to {_MAX_RUNS}")
    names = only or list(ALL)
    unknown = [n for n in names if n not in ALL]
    if unknown:
        raise fail(f"--only {unknown[0]!r}: choose from {', '.join(ALL)}")

    def show(c: Check) -> None:
        typer.echo(f"{'pass' if c.passed else 'FAIL':4}  {c.name}: {c.measured}")

    checks = write_report(names, out, show, runs)
    if runs > 1:
        for c in checks:
            typer.echo(f"{c.name}: {c.measured['runs passed']} runs passed")
    typer.echo(f"report written to {out}", err=True)
    raise typer.Exit(0 if all(c.passed for c in checks) else 1)


def _nemesis(
    seconds: float,
    seed: int,
    *,
    signals: bool,
    report: bool,
    out: Path,
    only: list[str] | None,
    runs: int,
) -> NoReturn:
    """Run the nemesis, show it, add its row to the report if asked; exits."""
    if not (seconds > 0 and seconds <= _MAX_NEMESIS):
        raise fail(f"--nemesis: {seconds:g} s: give seconds above 0, at most {_MAX_NEMESIS:g}")
    if seed < 0:
        raise fail(f"--seed: {seed}: give a seed of 0 or more")
    if only:
        raise fail("--only: not with --nemesis")
    if runs != 1:
        raise fail(f"--runs {runs}: not with --nemesis (run it again with another --seed)")
    run = run_nemesis(seconds, seed, signals=signals)
    show(run, typer.echo)
    if report:
        append_row(out, run.check())
        typer.echo(f"nemesis row added to {out}", err=True)
    raise typer.Exit(0 if run.passed else 1)


_MAX_NEMESIS = 24 * 3600.0
_MAX_RUNS = 1000


def register(app: typer.Typer) -> None:
    app.command()(reliability)
