"""Options and plumbing shared by the commands: the scenario options, `fail` (the one-line
error), id lists, running until a signal. The connection options are in `connection`."""

from __future__ import annotations

import asyncio
import contextlib
import gc
import re
import signal
import sys
from collections.abc import Callable, Coroutine, Sequence
from pathlib import Path
from typing import Annotated, Any

import typer

from coopsense.agents.filter_loader import FilterSpecError, check_filters
from coopsense.cli.commands.gathered import Command, gathered, option
from coopsense.cli.exits import EXIT_INTERRUPTED, EXIT_USAGE
from coopsense.cli.mission.attach import Given
from coopsense.protocol.scenario import Scenario, ScenarioError, load_scenario, parse_scenario

ScenarioFile = Annotated[
    Path | None, typer.Option("--scenario", "-s", help="Scenario file (.toml or .json).")
]
Seed = Annotated[int | None, typer.Option("--seed", help="Override the scenario's seed.")]
Filters = Annotated[
    list[str] | None,
    typer.Option(
        "--filter",
        help="A filter of your own that every sensor runs too: path/to/file.py:ClassName or "
        "an installed entry point (group coopsense.filters); repeat it for more. Added to the "
        "scenario's consensus.user_filters.",
    ),
]


def fail(message: str, code: int = EXIT_USAGE) -> typer.Exit:
    typer.echo(f"coopsense: {message}", err=True)
    return typer.Exit(code)


# a command-line option that sets a scenario field: (the flag, the dotted field, its value or
# None when not given)
Override = tuple[str, str, Any]


def output_folder(out: Path, option: str = "--out") -> Path:
    """`out`, made (with its parents) before anything runs, so that a folder that cannot be
    written is a one-line error naming it (exit 2), not a traceback after a whole mission."""
    if out.exists() and not out.is_dir():
        raise fail(f"{option} {out}: not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise fail(f"{option} {out}: {err.strerror or err}") from None
    return out


def scenario_from(
    path: Path | None,
    seed: int | None = None,
    overrides: Sequence[Override] = (),
    filters: Sequence[str] | None = None,
) -> Scenario:
    """The scenario file (or the paper scenario), with command-line overrides applied and the
    `filters` of --filter added to its user filters, every one loaded and built once (so a
    bad one is refused before anything starts). A bad value of an option is reported under
    the option's name, as the user typed it."""
    given = [o for o in [("--seed", "seed", seed), *overrides] if o[2] is not None]
    try:
        base = load_scenario(path) if path is not None else Scenario()
        data = base.model_dump(mode="json")
        for _, dotted, value in given:
            node = data
            *parents, leaf = dotted.split(".")
            for part in parents:
                node = node.setdefault(part, {})
            node[leaf] = value
        typed = {_absolute(spec): spec for spec in filters or ()}
        if filters:
            data["consensus"]["user_filters"] += [_absolute(spec) for spec in filters]
            given.append(("--filter", "consensus.user_filters", " ".join(filters)))
        sc = parse_scenario(data, source="the scenario with its command-line options")
    except ScenarioError as err:
        for where, why in err.problems:
            flag_value = _option_of(where, why, given)
            if flag_value is not None:
                raise fail(f"{flag_value[0]} {flag_value[1]}: {why}") from None
        raise fail(str(err)) from None
    try:
        check_filters(sc)
    except FilterSpecError as err:
        if err.spec in typed:
            raise fail(f"--filter {typed[err.spec]!r}: {err.why}") from None
        raise fail(f"consensus.user_filters {err}") from None
    return sc


def _option_of(where: str, why: str, given: Sequence[Override]) -> tuple[str, Any] | None:
    """The option (flag, value) a scenario's problem at field `where` comes from: the one
    that sets that field (or a field inside it); else, for a rule across the fields of a
    section (`where` the section, as a model's own check is), the one whose field the
    problem `why` names first. None: no option of `given` caused it."""
    for flag, dotted, value in given:
        if where == dotted or where.startswith(dotted + "."):
            return flag, value
    section = "" if where == "(scenario)" else where + "."
    named = [
        (found.start(), flag, value)
        for flag, dotted, value in given
        if dotted.startswith(section)
        and (found := re.search(rf"\b{re.escape(dotted.rsplit('.', 1)[-1])}\b", why))
    ]
    return min(named)[1:] if named else None


def _absolute(spec: str) -> str:
    """`path.py:Class` with the path made absolute if it names a file (every part, whatever
    its working directory, then loads the same one); anything else as typed."""
    path, colon, name = spec.rpartition(":")
    if colon and Path(path).expanduser().is_file():
        return f"{Path(path).expanduser().resolve()}:{name}"
    return spec


def scenario_options(command: Command) -> Command:
    """Give a command --scenario/-s and --seed, read into its `sc: Scenario` parameter (a bad
    file or seed exits 2 naming it, before the command runs)."""

    def read(scenario: Path | None, seed: int | None) -> Scenario:
        return scenario_from(scenario, seed)

    options = [option("scenario", ScenarioFile, None), option("seed", Seed, None)]
    return gathered("sc", options, read)(command)


def attach_scenario_options(command: Command) -> Command:
    """--scenario/-s and --seed for a command that attaches to a running swarm, read into its
    `given: Given` parameter (`cli.mission.attach`): the swarm says its scenario, and what is
    given here is only checked against it (a bad file or seed exits 2 naming it, before the
    command runs)."""

    def read(scenario: Path | None, seed: int | None) -> Given:
        sc = scenario_from(scenario, seed)
        said = [f"--scenario {scenario}"] if scenario is not None else []
        said += [f"--seed {seed}"] if seed is not None else []
        fields = None if scenario is not None else ("seed",) if seed is not None else ()
        return Given(sc, " ".join(said), fields)

    options = [option("scenario", ScenarioFile, None), option("seed", Seed, None)]
    return gathered("given", options, read)(command)


def mission_scenario_options(command: Command) -> Command:
    """`scenario_options` and --filter, for a command that runs a part of the mission (a bad
    filter exits 2 naming it, before the command runs)."""

    def read(scenario: Path | None, seed: int | None, user_filter: list[str] | None) -> Scenario:
        return scenario_from(scenario, seed, filters=user_filter)

    options = [
        option("scenario", ScenarioFile, None),
        option("seed", Seed, None),
        option("user_filter", Filters, None),
    ]
    return gathered("sc", options, read)(command)


def parse_ids(spec: str, n: int, option: str = "--ids") -> list[int]:
    """'0-9,12,15-16' -> [0, ..., 9, 12, 15, 16], each below n (`option` names it in errors)."""
    ids: list[int] = []
    try:
        for part in spec.split(","):
            lo, _, hi = part.strip().partition("-")
            a, b = int(lo), int(hi) if hi else int(lo)
            if a > b:
                raise ValueError(part)
            ids.extend(range(a, b + 1))
    except ValueError:
        raise fail(f"{option} {spec!r}: use ranges like 0-9,12") from None
    bad = [i for i in ids if not 0 <= i < n]
    if bad:
        raise fail(f"{option}: sensor {bad[0]} does not exist (the scenario has {n})")
    if len(set(ids)) != len(ids):
        raise fail(f"{option} {spec!r} names a sensor twice")
    return ids


def run_until_signal(main: Callable[[asyncio.Event], Coroutine[Any, Any, int]]) -> int:
    """Run `main(stop)`; SIGINT or SIGTERM sets `stop`, a second one interrupts outright.

    What the process imported and built so far is frozen out of the cyclic garbage collector
    first: its full passes walked every one of those objects, stalled a sensor process for
    50-65 ms (half a real-time tick) and made its phases overrun. What the loop makes afterwards
    is still collected.
    """
    gc.collect()
    gc.freeze()

    async def runner() -> int:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        interrupted = []

        def on_signal() -> None:
            interrupted.append(True)
            if stop.is_set():
                raise KeyboardInterrupt
            stop.set()

        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, on_signal)
        code = await main(stop)
        return EXIT_INTERRUPTED if interrupted else code

    try:
        return asyncio.run(runner())
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED


def echo_err(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


# `run` and `replay` both write a mission's outputs, animation included
Out = Annotated[Path, typer.Option("--out", help="Folder for figures and metrics.json.")]
Animation = Annotated[
    bool,
    typer.Option(
        "--animation/--no-animation",
        help="Write flock.gif: the flock building a sensor's map, up to 40 pictures over the "
        "mission.",
    ),
]
