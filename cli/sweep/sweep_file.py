"""A sweep file: a small TOML file, beside a scenario, that says what `coopsense sweep` runs.

    scenario = "my.toml"            # optional: relative to this file; default the paper's
    seeds = 20                      # optional: how many seeds (from the scenario's seed)
    maps = "all"                    # optional: the built-in filters that run
    [set]                           # each field and the values it takes (a product)
    "radio.loss" = [0, 0.1, 0.3]
    sensors.count = [10, 20, 40]

Options on the command line win over the file (`--seeds`, `--scenario`, `--maps`), and its
`--set` adds axes to the file's (one field may not be swept twice).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from coopsense.cli.sweep.grid import Axis, SweepError, axes_from_table


class _SweepFileModel(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    scenario: str | None = Field(None, description="the scenario file, relative to this one")
    seeds: Annotated[int, Field(ge=1)] | None = Field(None, description="how many seeds")
    maps: str | list[str] | None = Field(None, description="the built-in filters that run")
    set: dict[str, Any] = Field(default_factory=dict, description="the swept fields")


@dataclass(frozen=True)
class SweepFile:
    """What a sweep file says (None: it does not say)."""

    path: Path
    scenario: Path | None
    seeds: int | None
    maps: str | None
    axes: tuple[Axis, ...]


def read_sweep_file(path: Path) -> SweepFile:
    """Read and check the sweep file at `path` (SweepError naming the file and the entry)."""
    origin = f"sweep file {path}"
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise SweepError(f"{origin}: cannot be read: {err.strerror or err}") from None
    except tomllib.TOMLDecodeError as err:
        raise SweepError(f"{origin} does not parse: {err}") from None
    try:
        spec = _SweepFileModel.model_validate(data)
    except ValidationError as err:
        said = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or '(file)'}: {e['msg']}" for e in err.errors()
        )
        raise SweepError(f"{origin}: {said}") from None
    scenario = (path.parent / spec.scenario) if spec.scenario is not None else None
    maps = ",".join(spec.maps) if isinstance(spec.maps, list) else spec.maps
    axes = tuple(axes_from_table(spec.set, f"{origin}: set"))
    return SweepFile(path, scenario, spec.seeds, maps, axes)
