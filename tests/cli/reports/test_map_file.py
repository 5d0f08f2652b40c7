"""A map file appears whole or not at all."""

from __future__ import annotations

from pathlib import Path
from typing import IO

import pytest

from coopsense.cli.reports.map_file import write_atomically


def test_a_failed_write_leaves_nothing_behind(tmp_path: Path) -> None:
    target = tmp_path / "m.json"
    target.write_text("old")

    def half_then_fail(f: IO[bytes]) -> None:
        f.write(b"{half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        write_atomically(target, half_then_fail)
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["m.json"]
