"""cli/reports/watch_table.py: the channel's columns are there when the swarm bounds it."""

import io

from rich.console import Console

from coopsense.cli.mission.snapshot import SensorRow, Snapshot
from coopsense.cli.reports.watch_table import render


def shown(*, bounded: bool) -> str:
    row = SensorRow(
        id=0, alive=True, tick=299, neighbours=7, known=0.93, map_error=0.0123,
        disagreement=0.00456, frames_in=12345, frames_out=1800, bytes_out=6543210,
        dropped=1234, channel=4321, refused=3,
    )  # fmt: skip
    parts = {"world": True, "radio": True, "fusion": True}
    snap = Snapshot("s", 1, "stream", parts, 299, 600, [row], {}, channel_bounded=bounded)
    console = Console(file=io.StringIO(), width=120, color_system=None)
    console.print(render(snap))
    text = console.file.getvalue()  # type: ignore[attr-defined]
    assert isinstance(text, str)
    return text


def test_an_unbounded_channel_keeps_the_table_to_80_columns() -> None:
    text = shown(bounded=False)
    assert "chan" not in text
    assert "kB out" not in text
    assert " 1234 " in text  # the drops
    assert max(len(line) for line in text.splitlines()) <= 80


def test_a_bounded_channel_shows_the_kilobytes_sent_and_the_deliveries_it_lost() -> None:
    text = shown(bounded=True)
    header = next(line for line in text.splitlines() if "chan" in line)
    assert header.split()[-4:] == ["out", "drops", "chan", "refused"]
    row = next(line for line in text.splitlines() if line.split()[:2] == ["0", "alive"])
    assert row.split()[-4:] == ["6543", "1234", "4321", "3"]
