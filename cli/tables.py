"""Tables that fit the terminal: never a number cut short.

rich shrinks a table that is wider than its console and cuts what does not fit (`2.495…`).
`fitted` keeps a table that fits as it is and lays out one that does not vertically: a small
two-column table per row, each cell beside its column's header.
"""

from __future__ import annotations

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
