"""`coopsense sweep`: the reference over a grid of scenario values and seeds, in parallel.

Thin: options in, a plan (`cli.sweep.grid`, checked whole before anything runs), an executor
(this machine's worker processes, or a Dask scheduler), the run (`cli.sweep.driver`), the
outputs (`cli.reports.sweep`). Exit codes: 0 done, 1 a mission failed (its row says why; the
rest ran), 2 bad input, 130 interrupted (the finished missions kept; --resume runs the rest).
"""

from __future__ import annotations

import contextlib
import json
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer
from rich.console import Console

from coopsense.agents.filter_loader import FilterSpecError, check_filters
from coopsense.cli.commands.common import Filters, fail, output_folder, scenario_from
from coopsense.cli.exits import EXIT_FAILED, EXIT_INTERRUPTED
from coopsense.cli.reports.progress import ProgressBar
from coopsense.cli.reports.sweep import print_summary, summary_json, write_outputs
from coopsense.cli.sweep.cluster import DaskCluster
from coopsense.cli.sweep.driver import Executor, SweepRun, run_sweep
from coopsense.cli.sweep.grid import (
    Plan,
    SweepError,
    distinct_axes,
    label,
    parse_filters,
    parse_set,
    plan_missions,
    seed_range,
)
from coopsense.cli.sweep.local import LocalPool, cores
from coopsense.cli.sweep.store import SweepFolder
from coopsense.cli.sweep.sweep_file import read_sweep_file
from coopsense.protocol.scenario import FILTERS, ScenarioError

DEFAULT_OUT = Path("out/sweep")
DEFAULT_SEEDS = 10

SweepFileArg = Annotated[
    Path | None,
    typer.Argument(
        help="A sweep file (TOML: scenario, seeds, maps and a [set] table of fields and "
        "their values); the options below add to it or override it.",
        show_default=False,
    ),
]
Set = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        help="A scenario field and the values it takes, FIELD=V1,V2,... (e.g. "
        "sensors.count=10,20,40; radio.loss=0,0.1 is the loss probability). Several make "
        "a product.",
    ),
]
Seeds = Annotated[
    int | None,
    typer.Option(
        "--seeds",
        min=1,
        help=f"Seeds per point, from the scenario's seed (or --seed) on (default {DEFAULT_SEEDS}).",
        show_default=False,
    ),
]
FirstSeed = Annotated[
    int | None, typer.Option("--seed", min=0, help="The first seed (default: the scenario's).")
]
ScenarioPath = Annotated[
    Path | None, typer.Option("--scenario", "-s", help="Scenario file (.toml or .json).")
]
Maps = Annotated[
    str | None,
    typer.Option(
        "--maps",
        help="The built-in filters that run: stream, ratio, design1, design2, a "
        "comma-separated list, or all (the default); --filter's run too.",
        show_default=False,
    ),
]
Workers = Annotated[
    int | None,
    typer.Option(
        "--workers",
        min=1,
        help="Worker processes on this machine (default: one per core).",
        show_default=False,
    ),
]
Scheduler = Annotated[
    str | None,
    typer.Option(
        "--scheduler",
        help="Run on the Dask scheduler at this address (tcp://host:8786) instead of this "
        "machine's cores (pip install 'coopsense\\[cluster]').",
    ),
]
Out = Annotated[
    Path, typer.Option("--out", help="Folder for the tables, summary.md, figures and journal.")
]
Resume = Annotated[
    bool, typer.Option("--resume", help="Run the missions --out's sweep has not finished.")
]
Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar and no table.")]
AsJson = Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")]


def sweep(
    sweep_file: SweepFileArg = None,
    set_: Set = None,
    seeds: Seeds = None,
    seed: FirstSeed = None,
    scenario_file: ScenarioPath = None,
    user_filter: Filters = None,
    maps: Maps = None,
    workers: Workers = None,
    scheduler: Scheduler = None,
    out: Out = DEFAULT_OUT,
    resume: Resume = False,
    quiet: Quiet = False,
    as_json: AsJson = False,
) -> None:
    """Run the reference over a grid of scenario values and seeds, in parallel."""
    given = (sweep_file, set_, seeds, seed, scenario_file, user_filter, maps)
    try:
        if resume and all(option is None for option in given):
            plan = stored_plan(out)
        else:
            plan = read_plan(sweep_file, set_ or [], seeds, seed, scenario_file, user_filter, maps)
        plan_missions(plan)  # every point through the Scenario model, before anything runs
        with executor(workers, scheduler) as run_missions:
            folder = output_folder(out)
            start = time.perf_counter()
            with ProgressBar("sweep", quiet=quiet or as_json) as bar, interrupt_on_sigterm():
                run = run_sweep(plan, folder, run_missions, resume=resume, progress=bar)
    except SweepError as err:
        raise fail(str(err)) from None
    except KeyboardInterrupt:  # before a mission ran (run_sweep keeps what finished)
        raise fail("interrupted before any mission ran", EXIT_INTERRUPTED) from None
    write_outputs(folder, run, figures=not run.interrupted)
    if as_json:
        typer.echo(json.dumps(summary_json(run, folder), indent=2, allow_nan=False))
    elif not quiet:
        print_summary(run, Console(), folder, time.perf_counter() - start)
    finish(run, folder)


def read_plan(
    sweep_file: Path | None,
    sets: list[str],
    seeds: int | None,
    seed: int | None,
    scenario_file: Path | None,
    user_filter: list[str] | None,
    maps: str | None,
) -> Plan:
    """The plan the options and the sweep file give (SweepError, or exit 2, naming a bad one)."""
    spec = read_sweep_file(sweep_file) if sweep_file is not None else None
    path = scenario_file or (spec.scenario if spec is not None else None)
    scenario = scenario_from(path, seed, filters=user_filter)
    axes = distinct_axes([*(spec.axes if spec else ()), *(parse_set(text) for text in sets)])
    in_file = f"sweep file {sweep_file}: "
    count, seeds_said = (seeds, "--seeds") if seeds else (spec and spec.seeds, in_file + "seeds")
    chosen, maps_said = (maps, "--maps") if maps else (spec and spec.maps, in_file + "maps")
    return Plan(
        scenario=scenario,
        axes=axes,
        seeds=seed_range(scenario.seed, count or DEFAULT_SEEDS, seeds_said),
        filters=parse_filters(chosen, maps_said) if chosen else FILTERS,
    )


def stored_plan(out: Path) -> Plan:
    """The plan of the sweep in `out`, for `--resume` alone (its user filters loaded again)."""
    stored = SweepFolder(out).plan()
    if stored is None:
        raise SweepError(f"--resume: {out} holds no sweep")
    try:
        plan = Plan.from_json(stored)
        check_filters(plan.scenario)
    except (KeyError, TypeError, ScenarioError) as err:
        raise SweepError(f"--resume: {out}'s sweep.json is not a sweep plan: {err}") from None
    except FilterSpecError as err:
        raise SweepError(f"--resume: {out}'s sweep: consensus.user_filters {err}") from None
    return plan


@contextlib.contextmanager
def executor(workers: int | None, scheduler: str | None) -> Iterator[Executor]:
    """Where the missions run: the Dask scheduler if given, else worker processes here."""
    if scheduler is not None:
        if workers is not None:
            raise SweepError("--workers: the cluster's workers are the scheduler's, not ours")
        with DaskCluster(scheduler) as cluster:
            yield cluster
    else:
        yield LocalPool(workers or cores())


@contextlib.contextmanager
def interrupt_on_sigterm() -> Iterator[None]:
    """SIGTERM ends the sweep as Ctrl-C does: what finished is kept."""

    def interrupt(_sig: int, _frame: Any) -> NoReturn:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def finish(run: SweepRun, folder: Path) -> None:
    """Exit as the run ended: interrupted (130), a mission failed (1), or done."""
    done = len(run.outcomes)
    if run.interrupted:
        raise fail(
            f"interrupted: {done} of {len(run.missions)} missions finished, kept in {folder}; "
            f"coopsense sweep --out {folder} --resume runs the rest",
            EXIT_INTERRUPTED,
        )
    if run.failed:
        first = run.failed[0]
        raise fail(
            f"{len(run.failed)} of {len(run.missions)} missions failed "
            f"({label(run.missions[first.mission])}: {first.error}); their rows in "
            f"{folder / 'missions.csv'} say why",
            EXIT_FAILED,
        )


def register(app: typer.Typer) -> None:
    app.command()(sweep)
