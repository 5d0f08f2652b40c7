"""A sweep's folder: its plan, the journal of the missions it finished, its tables.

The journal (`missions.jsonl`) gets a line per finished mission as it finishes, flushed to
disk, so an interrupted sweep (Ctrl-C, a kill, the machine going down) keeps every mission
it finished; `--resume` reads the plan back (`sweep.json`) and runs the rest. A line cut short
by a crash is dropped on reading, and the journal is rewritten without it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from coopsense.cli.sweep.grid import SweepError
from coopsense.cli.sweep.mission import Outcome

PLAN = "sweep.json"
JOURNAL = "missions.jsonl"
TABLE = "missions.csv"
SUMMARY = "summary.csv"


class SweepFolder:
    """The folder `path` of one sweep."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def plan(self) -> dict[str, Any] | None:
        """The plan stored in the folder (None: no sweep there yet)."""
        file = self.path / PLAN
        if not file.exists():
            return None
        try:
            data = json.loads(file.read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            raise SweepError(f"{file} cannot be read: {err}") from None
        if not isinstance(data, dict):
            raise SweepError(f"{file} holds no sweep plan")
        return data

    def write_plan(self, plan: dict[str, Any]) -> None:
        _write(self.path / PLAN, json.dumps(plan, indent=2, allow_nan=False) + "\n")

    def outcomes(self) -> dict[int, Outcome]:
        """What the journal holds, by mission (a later line for a mission wins: a failed
        mission run again). A cut or unreadable line is dropped, and the file rewritten
        without it, so that what is appended next starts on a line of its own."""
        file = self.path / JOURNAL
        if not file.exists():
            return {}
        kept: dict[int, Outcome] = {}
        lines = file.read_text(encoding="utf-8").splitlines(keepends=True)
        good = []
        for line in lines:
            try:
                outcome = Outcome.from_json(json.loads(line))
            except (ValueError, KeyError, TypeError):
                continue
            if not line.endswith("\n"):
                continue
            kept[outcome.mission] = outcome
            good.append(line)
        if len(good) != len(lines):
            _write(file, "".join(good))
        return kept

    def append(self, outcome: Outcome) -> None:
        """Add `outcome` to the journal, on disk before this returns."""
        line = json.dumps(outcome.as_json(), allow_nan=False) + "\n"
        with (self.path / JOURNAL).open("a", encoding="utf-8") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())

    def write(self, name: str, text: str) -> Path:
        _write(self.path / name, text)
        return self.path / name


def _write(file: Path, text: str) -> None:
    """`text` into `file` whole or not at all (written beside it, then renamed over it)."""
    partial = file.with_name(file.name + ".partial")
    partial.write_text(text, encoding="utf-8")
    partial.replace(file)
