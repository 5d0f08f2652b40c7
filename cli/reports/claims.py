"""The claims of `coopsense reproduce --seeds N` in summary.md and on the terminal."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from rich import box
from rich.table import Table

from coopsense.cli.reports.summary import fmt, md_table

HEADER = ["claim", "measured per seed", "first seed", "mean", "95% interval", "verdict"]


def _digits(claim: Mapping[str, Any]) -> int:
    """Significant digits enough to tell the interval's ends and its mean apart (a filter
    within 1e-6 of the centre's has 1 [1, 1] at four)."""
    values = [claim[k] for k in ("ci95_low", "mean", "ci95_high")]
    if any(v is None for v in values):
        return 4
    return next((p for p in range(4, 13) if len({f"{v:.{p}g}" for v in values}) == 3), 12)


def _rows(claims: Mapping[str, Any]) -> list[list[str]]:
    rows = []
    for c in claims["claims"]:
        p = _digits(c)

        def num(x: float | None, p: int = p) -> str:
            return fmt(x) if x is None else f"{x:.{p}g}"

        interval = (
            "n/a" if c["ci95_low"] is None else f"[{num(c['ci95_low'])}, {num(c['ci95_high'])}]"
        )
        rows.append(
            [c["claim"], c["measure"], num(c["first_seed"]), num(c["mean"]), interval, c["verdict"]]
        )
    return rows


def claims_markdown(claims: Mapping[str, Any]) -> str:
    seeds = claims["seeds"]
    parts = [
        f"## The claims over {len(seeds)} seeds ({seeds[0]}-{seeds[-1]})",
        "",
        "Each claim measured on every seed's mission (the figures are the first seed's), its "
        "mean and 95% interval over the seeds (Student's t; a comparison of two filters is "
        "paired within each seed), and whether the seeds settle it: settled one way when the "
        "whole interval is on one side (of 0 for a difference, of 1 for a ratio to the "
        "centralized fusion's RMSE, RMSE/C). Fig 4 counts a filter that did not converge "
        f"within {claims['fig4_max_iterations']} iterations as that many.",
        "",
        md_table(HEADER, _rows(claims)),
        "",
    ]
    if claims["failed"]:
        parts += [f"- {f['mission']} failed: {f['error']}" for f in claims["failed"]]
        parts.append("")
    return "\n".join(parts)


def claims_table(claims: Mapping[str, Any]) -> Table:
    """The terminal's: the claim, the mean, the interval and the verdict."""
    table = Table(title=f"The claims over {len(claims['seeds'])} seeds", box=box.SIMPLE_HEAD)
    for column in ("claim", "mean", "95% interval", "verdict"):
        table.add_column(column, justify="right" if column == "mean" else "left")
    for row in _rows(claims):
        table.add_row(row[0], row[3], row[4], row[5])
    return table
