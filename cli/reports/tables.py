"""Tables that fit the terminal: never a number cut short.

rich shrinks a table that is wider than its console and cuts what does not fit (`2.495…`).
`fitted` keeps a table that fits as it is and lays out one that does not vertically: a small
two-column table per row, each cell beside its column's header.
"""

from __future__ import annotations

from typing import Any

from rich import box
from rich.console import Console, Group, RenderableType
from rich.measure import Measurement
from rich.table import Table

_UNBOUNDED = 1_000_000


def fitted(table: Table, console: Console) -> RenderableType:
    """`table` if the console is wide enough for all of it, else its rows one under another."""
    unbounded = console.options.update(max_width=_UNBOUNDED)  # else it measures within the width
    if Measurement.get(console, unbounded, table).maximum <= console.width:
        return table
    headers = [str(column.header).replace("\n", " ") for column in table.columns]
    columns = [list(column.cells) for column in table.columns]
    title = str(table.title or "")
    parts: list[RenderableType] = []
    for k in range(table.row_count):
        cells = [col[k] if k < len(col) else "" for col in columns]
        row = Table(
            title=f"{title}: {headers[0]} {cells[0]}" if title else f"{headers[0]} {cells[0]}",
            box=box.SIMPLE_HEAD,
            show_header=False,
        )
        row.add_column(no_wrap=True)
        row.add_column(justify="right", no_wrap=True)
        for header, cell in zip(headers[1:], cells[1:], strict=True):
            row.add_row(header, cell)
        parts.append(row)
    return Group(*parts)


def rows_table(title: str, rows: list[dict[str, Any]]) -> Table:
    """A benchmark's rows as a table: a column per key, floats to 4 significant digits."""
    table = Table(title=title)
    columns = list(dict.fromkeys(col for row in rows for col in row))  # a failed row has fewer
    for col in columns:
        table.add_column(col, justify="right")
    for row in rows:
        cells = (row.get(col, "-") for col in columns)
        table.add_row(*(f"{v:.4g}" if isinstance(v, float) else str(v) for v in cells))
    return table
