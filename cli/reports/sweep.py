"""What `coopsense sweep` writes and prints: the tidy table, the summary (CSV, markdown, the
terminal's table, JSON) and the figures."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rich import box
from rich.console import Console
from rich.table import Table

from coopsense.cli.reports.summary import fmt, json_safe, md_table
from coopsense.cli.reports.sweep_figures import sweep_figures
from coopsense.cli.reports.tables import fitted
from coopsense.cli.sweep.driver import SweepRun
from coopsense.cli.sweep.grid import label, shown
from coopsense.cli.sweep.stats import Interval
from coopsense.cli.sweep.store import SUMMARY, TABLE, SweepFolder
from coopsense.cli.sweep.table import (
    Summary,
    csv_text,
    summaries,
    summary_columns,
    summary_rows,
    tidy_columns,
    tidy_rows,
)

SUMMARY_MD = "summary.md"
SHOWN = "rmse_ratio"  # the terminal's and summary.md's measure


def write_outputs(folder: Path, run: SweepRun, *, figures: bool = True) -> list[Path]:
    """The tables (and, unless told not to, summary.md and the figures) into `folder`."""
    store = SweepFolder(folder)
    rows = summaries(run.missions, run.outcomes)
    written = [
        store.write(TABLE, csv_text(tidy_columns(run.plan), tidy_rows(run.missions, run.outcomes))),
        store.write(SUMMARY, csv_text(summary_columns(run.plan), summary_rows(rows))),
    ]
    if figures:
        written.append(store.write(SUMMARY_MD, summary_markdown(run, rows)))
        written += sweep_figures(folder, run.plan, rows)
    return written


def interval_text(interval: Interval) -> str:
    if interval.low is None or interval.high is None:
        return "n/a"
    return f"[{fmt(interval.low)}, {fmt(interval.high)}]"


def _shown_rows(rows: list[Summary]) -> list[list[str]]:
    return [
        [
            *(shown(v) for _, v in s.params),
            s.map,
            str(s.interval.n),
            fmt(s.interval.mean),
            interval_text(s.interval),
        ]
        for s in rows
        if s.measure == SHOWN
    ]


def _header(run: SweepRun) -> list[str]:
    return [*run.plan.fields, "map", "seeds", "RMSE/C mean", "95% interval"]


def summary_markdown(run: SweepRun, rows: list[Summary]) -> str:
    plan = run.plan
    seeds = plan.seeds
    axes = [f"`{a.field}` = {', '.join(shown(v) for v in a.values)}" for a in plan.axes]
    parts = [
        f"# coopsense sweep: scenario `{plan.scenario.name}`",
        "",
        f"{len(run.missions)} missions: seeds {seeds[0]}-{seeds[-1]} ({len(seeds)})"
        + (f" at every point of {' x '.join(axes)}" if axes else "")
        + f"; filters {', '.join(plan.filters)}"
        + (
            f" and yours ({', '.join(plan.scenario.consensus.user_maps)})"
            if plan.scenario.consensus.user_maps
            else ""
        )
        + f". {len(run.outcomes)} finished, {len(run.failed)} of them failed.",
        "",
        "## RMSE over the centre's, per point and map",
        "",
        "The mean over the seeds of each map's per-sensor mean RMSE divided by the centralized "
        "fusion's on the same mission, with its 95% interval (Student's t). Every measure, "
        f"with the flock's: `{SUMMARY}`; every mission: `{TABLE}`.",
        "",
        md_table(_header(run), _shown_rows(rows)),
        "",
    ]
    if run.failed:
        parts += ["## Failed missions", ""]
        parts += [f"- {label(run.missions[o.mission])}: {o.error}" for o in run.failed]
        parts.append("")
    return "\n".join(parts)


def print_summary(run: SweepRun, console: Console, out: Path, seconds: float) -> None:
    """The terminal's table, then what ran and where the outputs are."""
    rows = summaries(run.missions, run.outcomes)
    table = Table(
        title="RMSE / the centre's: mean and 95% interval over the seeds",
        box=box.SIMPLE_HEAD,
        padding=(0, 1, 0, 0),
        show_edge=False,
    )
    for k, column in enumerate(_header(run)):
        # two-line headers keep the columns as narrow as their values
        header = column.replace(" ", "\n", 1) if k > len(run.plan.fields) else column
        table.add_column(header, justify="left" if k <= len(run.plan.fields) else "right")
    for row in _shown_rows(rows):
        table.add_row(*row)
    console.print(fitted(table, console))
    figures = len(list(out.glob("sweep_*.png")))
    console.print(
        f"{len(run.outcomes)} of {len(run.missions)} missions finished ({run.ran} run now in "
        f"{seconds:.1f} s, {len(run.failed)} failed); {TABLE}, {SUMMARY}, {SUMMARY_MD} and "
        f"{figures} figures in {out}",
        highlight=False,
    )


def summary_json(run: SweepRun, out: Path) -> dict[str, Any]:
    """The sweep's summary as JSON (`--json`)."""
    rows = summaries(run.missions, run.outcomes)
    return dict(
        json_safe(
            {
                "missions": len(run.missions),
                "finished": len(run.outcomes),
                "ran": run.ran,
                "interrupted": run.interrupted,
                "failed": [
                    {"mission": label(run.missions[o.mission]), "error": o.error}
                    for o in run.failed
                ],
                "summary": summary_rows(rows),
                "out": str(out),
            }
        )
    )
