"""A table that does not fit its console is laid out row by row, never with a number cut."""

import io
from typing import Any

from rich.console import Console

from coopsense.cli.reports.tables import fitted, rows_table

# a row of `coopsense bench bus` as its benchmark returns it
BUS_ROW: dict[str, object] = {
    "payload_bytes": 10240,
    "raw_zenoh_msgs_per_s": 128433.25,
    "bus_msgs_per_s": 74412.5,
    "bus_over_raw": 0.579381,
    "raw_MB_per_s": 1315.157,
    "bus_MB_per_s": 761.984,
    "dropped": 0,
}


def shown(width: int, rows: list[dict[str, Any]]) -> str:
    console = Console(file=io.StringIO(), width=width, color_system=None)
    console.print(fitted(rows_table("Bus into asyncio vs raw zenoh-python", rows), console))
    text = console.file.getvalue()  # type: ignore[attr-defined]
    assert isinstance(text, str)
    return text


def test_on_80_columns_every_number_and_header_is_whole() -> None:
    text = shown(80, [BUS_ROW, BUS_ROW | {"payload_bytes": 64}])
    assert "…" not in text
    for key, value in BUS_ROW.items():
        assert key in text
        assert (f"{value:.4g}" if isinstance(value, float) else str(value)) in text
    assert max(len(line) for line in text.splitlines()) <= 80


def test_a_table_that_fits_is_kept_as_it_is() -> None:
    row: dict[str, object] = {"runs": 9, "median_s": 0.21}
    text = shown(80, [row])
    assert sum("median_s" in line for line in text.splitlines()) == 1  # one header row
    assert "0.21" in text
