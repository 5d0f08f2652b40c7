"""One sensor's map as a file, PNG or JSON (for `coopsense map`).

The JSON holds the tick, the variant, the grid and its shape, and the estimate and confidence as
rows of the grid (row iy, column ix: the cell at x = x_min + ix * hx, y = y_min + iy * hy), with
null where the sensor knows nothing. The PNG shows the estimate and the confidence over the area,
unknown cells grey. The file appears whole or not at all: it is written to a temporary file
beside it, then renamed.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np

from coopsense.cli.mission.snapshot import FloatArray, map_of
from coopsense.cli.reports import figures
from coopsense.protocol.messages import MapReply
from coopsense.protocol.scenario import GridSpec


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
        estimate, confidence = map_of(reply, variant)
        title = f"sensor {agent}, tick {reply.tick}"
        fig = figures.sensor_map(grid, estimate, confidence, variant, title)
        write_atomically(path, lambda f: fig.savefig(f, format="png", dpi=figures.DPI))
