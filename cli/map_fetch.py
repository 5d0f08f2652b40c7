"""`coopsense map --agent I --out FILE`: one sensor's map from a running swarm, as PNG or JSON.

The file's suffix picks the format. The JSON holds the tick, the variant, the grid and its
shape, and the estimate and confidence as rows of the grid (row iy, column ix: the cell at
x = x_min + ix * hx, y = y_min + iy * hy), with null where the sensor knows nothing. The PNG
shows the estimate and the confidence over the area, unknown cells grey. The file appears
whole or not at all: it is written to a temporary file beside it, then renamed.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Annotated, Any

import numpy as np
import typer
from matplotlib.figure import Figure

from coopsense.agents.fusion import answer_map
from coopsense.cli.common import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_USAGE,
    Cfg,
    Connect,
    Listen,
    Mode,
    Password,
    ScenarioFile,
    Seed,
    Swarm,
    User,
    ZenohConfig,
    bus_config,
    fail,
    run_until_signal,
    scenario_from,
    swarm_name,
)
from coopsense.cli.figures import _CONF_CMAP, DPI, _finite_range, _show_map
from coopsense.cli.snapshot import FloatArray, map_of, parse_map, pick_variant
from coopsense.protocol.bus import Bus, BusConfig, BusError, QueryError
from coopsense.protocol.keys import DEFAULT_SWARM, Keys
from coopsense.protocol.messages import MapReply
from coopsense.protocol.scenario import FILTERS, GridSpec, Scenario

FORMATS = (".png", ".json")
_RETRY = 0.1  # seconds between queries while the sensor does not answer


class FetchError(RuntimeError):
    """The map could not be had; `code` is the exit code."""

    def __init__(self, message: str, code: int = EXIT_FAILED) -> None:
        super().__init__(message)
        self.code = code


async def fetch_map(
    config: BusConfig,
    swarm: str,
    agent: int,
    n_cells: int,
    timeout: float,  # noqa: ASYNC109 - the whole fetch's bound, passed to each query
    stop: asyncio.Event | None = None,
) -> MapReply:
    """Sensor `agent`'s MapReply, asking again until it answers well or `timeout` passes."""
    key = Keys(swarm).agent_map(agent)
    stop = stop or asyncio.Event()
    async with await Bus.open(config) as bus:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        refused: str | None = None
        while not stop.is_set():
            remaining = deadline - loop.time()
            if remaining <= 0:
                break
            try:
                items = await bus.get(key, timeout=remaining)
            except QueryError as err:
                items, refused = err.replies, "an error reply"
            for item in items:
                reply = parse_map(item.payload, n_cells)
                if not isinstance(reply, str):
                    return reply
                if reply == "wrong-grid":  # asking again will not change the grid
                    raise FetchError(
                        f"sensor {agent}'s map does not fit the scenario's grid of {n_cells} "
                        "cells: give the --scenario the swarm runs",
                        EXIT_USAGE,
                    )
                refused = reply
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), min(_RETRY, max(deadline - loop.time(), 0)))
    if stop.is_set():
        raise FetchError("interrupted", EXIT_INTERRUPTED)
    if refused is not None:
        raise FetchError(f"sensor {agent} answered, but not with a usable map ({refused})")
    where = ", ".join(config.connect) or "the zenoh network"
    raise FetchError(
        f"no answer from sensor {agent} of swarm {swarm!r} within {timeout:g} s on {where}"
    )


# -- writing ------------------------------------------------------------------------------


def _rows(grid: GridSpec, values: FloatArray) -> list[list[float | None]]:
    """A flat map as rows of the grid, None where it is NaN."""
    image = np.asarray(values, dtype=np.float64).reshape(grid.cells_y, grid.cells_x)
    return [[None if np.isnan(v) else float(v) for v in row] for row in image.tolist()]


def map_document(
    swarm: str, agent: int, reply: MapReply, variant: str, grid: GridSpec
) -> dict[str, Any]:
    estimate, confidence = map_of(reply, variant)
    return {
        "swarm": swarm,
        "agent": agent,
        "source": reply.source,
        "tick": reply.tick,
        "variant": variant,
        "grid": grid.model_dump(mode="json"),
        "shape": [grid.cells_y, grid.cells_x],
        "known_cells": int((~np.isnan(estimate)).sum()),
        "estimate": _rows(grid, estimate),
        "confidence": _rows(grid, confidence),
    }


def map_figure(agent: int, reply: MapReply, variant: str, grid: GridSpec) -> Figure:
    """Two panels: the estimate (grey where unknown) and its confidence (grey where zero)."""
    estimate, confidence = map_of(reply, variant)
    fig = Figure(figsize=(8.6, 3.9), layout="constrained")
    ax = fig.add_subplot(1, 2, 1)
    vmin, vmax = _finite_range([estimate])
    _show_map(fig, ax, grid, estimate, vmin=vmin, vmax=vmax)
    ax.set_title(f"estimate ({variant})", fontsize=9)
    ax = fig.add_subplot(1, 2, 2)
    conf = np.where(confidence > 0, confidence, np.nan)
    vmin, vmax = _finite_range([conf])
    _show_map(fig, ax, grid, conf, vmin=vmin, vmax=vmax, cmap=_CONF_CMAP)
    ax.set_title("confidence", fontsize=9)
    fig.suptitle(f"sensor {agent}, tick {reply.tick}")
    return fig


def write_atomically(path: Path, write: Callable[[IO[bytes]], None]) -> None:
    """Write through a temporary file in the same folder, then rename it over `path`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 is for secrets, not for figures
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_map(
    path: Path, swarm: str, agent: int, reply: MapReply, variant: str, grid: GridSpec
) -> None:
    if path.suffix.lower() == ".json":
        doc = map_document(swarm, agent, reply, variant, grid)
        data = (json.dumps(doc, allow_nan=False) + "\n").encode()

        def dump(f: IO[bytes]) -> None:
            f.write(data)

        write_atomically(path, dump)
    else:
        fig = map_figure(agent, reply, variant, grid)
        write_atomically(path, lambda f: fig.savefig(f, format="png", dpi=DPI))


# -- the command --------------------------------------------------------------------------


def _check_request(out: Path, agent: int, timeout: float, scenario: Scenario) -> None:
    """Refuse, before connecting, what cannot work whatever the swarm says."""
    if out.suffix.lower() not in FORMATS:
        raise fail(f"--out {out}: the file must end in .png or .json")
    if out.is_dir():
        raise fail(f"--out {out} is a folder; name a .png or .json file")
    n = scenario.sensors.count
    if not 0 <= agent < n:
        raise fail(f"--agent {agent}: the swarm has sensors 0 to {n - 1}")
    if not timeout > 0:
        raise fail(f"--timeout {timeout:g}: must be a positive number of seconds")


def register(app: typer.Typer) -> None:
    @app.command("map")
    def map_(
        agent: Annotated[int, typer.Option("--agent", "-a", help="The sensor's id.")],
        out: Annotated[Path, typer.Option("--out", "-o", help="The file to write: .png or .json.")],
        variant: Annotated[
            str | None,
            typer.Option(
                "--variant",
                help="Which map: a filter (stream, ratio, design1, design2: its answer, as in "
                "`run --variant`) or one of its maps, e.g. ratio-normal (default: the "
                "scenario's answer).",
            ),
        ] = None,
        timeout: Annotated[
            float, typer.Option("--timeout", help="Seconds to wait for the sensor's answer.")
        ] = 10.0,
        connect: Connect = None,
        listen: Listen = None,
        mode: Mode = "client",
        config: ZenohConfig = None,
        cfg: Cfg = None,
        user: User = None,
        password: Password = None,
        scenario: ScenarioFile = None,
        seed: Seed = None,
        swarm: Swarm = DEFAULT_SWARM,
    ) -> None:
        """Fetch one sensor's map from a running swarm and write it as PNG or JSON."""
        sc = scenario_from(scenario, seed)
        _check_request(out, agent, timeout, sc)
        name = swarm_name(swarm)
        conf = bus_config(mode, connect, listen, config, cfg, user, password)
        got: list[MapReply] = []

        async def main(stop: asyncio.Event) -> int:
            got.append(await fetch_map(conf, name, agent, sc.grid.n_cells, timeout, stop))
            return 0

        try:
            code = run_until_signal(main)
        except BusError as err:
            raise fail(f"cannot reach the swarm: {err}", EXIT_FAILED) from None
        except FetchError as err:
            raise fail(str(err), err.code) from None
        if code == EXIT_INTERRUPTED or not got:
            raise fail("interrupted; nothing written", EXIT_INTERRUPTED)
        reply = got[0]
        if variant in FILTERS:
            variant = answer_map(variant)
        chosen = variant if variant is not None else pick_variant(sc, reply.variants)
        if chosen is None or chosen not in reply.variants:
            raise fail(
                f"--variant {chosen!r}: sensor {agent} has no such map; "
                f"choose one of {', '.join(reply.variants)}"
            )
        try:
            write_map(out, name, agent, reply, chosen, sc.grid)
        except OSError as err:
            raise fail(f"cannot write {out}: {err.strerror or err}", EXIT_FAILED) from None
        known = int((reply.known[reply.variants.index(chosen)] > 0).sum())
        typer.echo(
            f"wrote {out}: sensor {agent}, {chosen} at tick {reply.tick}, "
            f"{known} of {sc.grid.n_cells} cells known"
        )
