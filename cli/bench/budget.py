"""Benchmark of the frame budget: what mapping needs from the link (DESIGN.md §3.7).

In the reference, without loss, at 10 ticks a second, for the paper mission (whole) and the
large grid of `bench traffic` (100 sensors on 100 x 100, `large_ticks` ticks of which the last
`quiet` have sensing off):

- against the stream filter's frame budget (`BUDGETS`: 256 B to 5.3 kB, and unbounded) on an
  unlimited channel;
- for the paper mission, against the channel's capacity (`bench channel`'s) with frames whole
  and with the budgets of `ON_CHANNEL`.

Each row is `bench channel`'s (`one_run`): the stream's and the per-tick ratio filter's RMSE
over the centre's (the ratio filter sends whole maps, whatever the budget), at the end and
over the mission, and the stream's frames: the share cut, the share over the budget, their
mean and largest size. `default_budget` is the smallest budget whose paper mission ends within
1.001x of the unbounded one's (the rule `consensus.frame_bytes`' default was chosen by), and
the figure, `budget.png` in `out`, draws both axes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from coopsense.cli.bench.channel import CAPACITIES, one_run
from coopsense.cli.bench.traffic import large_grid
from coopsense.protocol.scenario import Scenario

BUDGETS: tuple[int | None, ...] = (256, 512, 1024, 2048, 5300, None)
ON_CHANNEL: tuple[int | None, ...] = (None, 512, 1024)
PAPER, LARGE = "paper", "100 sensors, 100x100"
WITHIN = 1.001  # the default's rule: this close to unbounded on the paper mission, at the end


def bench_budget(
    large_ticks: int = 300, quiet: int = 40, out: Path = Path("out/bench")
) -> dict[str, Any]:
    """The rows of both axes, the default budget the rule picks, and the figure's path."""
    paper, large = Scenario(), large_grid(large_ticks, quiet)
    by_budget = [one_run(PAPER, paper, None, b) for b in BUDGETS]
    by_budget += [one_run(LARGE, large, None, b) for b in BUDGETS]
    by_capacity = [one_run(PAPER, paper, c, b) for c in CAPACITIES for b in ON_CHANNEL]
    figure = out / "budget.png"
    draw(by_budget, by_capacity, figure)
    return {
        "by_budget": by_budget,
        "by_capacity": by_capacity,
        "default_budget": default_budget([r for r in by_budget if r["mission"] == PAPER]),
        "figure": str(figure),
    }


def default_budget(rows: list[dict[str, Any]]) -> int | None:
    """The smallest budget whose stream ends within WITHIN of the unbounded row's (None: no
    budget does)."""
    whole = next(r for r in rows if r["frame_bytes"] == "unbounded")
    bound = WITHIN * whole["stream_over_centre_end"]
    fits = [
        r["frame_bytes"]
        for r in rows
        if r["frame_bytes"] != "unbounded" and r["stream_over_centre_end"] <= bound
    ]
    return min(fits, default=None)


def draw(by_budget: list[dict[str, Any]], by_capacity: list[dict[str, Any]], path: Path) -> None:
    """Left: the stream's RMSE over the centre's at the end against the budget, per mission,
    the ratio filter's dashed. Right: the paper mission's against the channel's capacity,
    per budget."""
    import matplotlib  # noqa: PLC0415 - only this bench draws

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    _axis(left, by_budget, "mission", "frame_bytes", "frame budget (bytes)")
    _axis(right, by_capacity, "frame_bytes", "capacity_B_per_s", "channel capacity (B/s)")
    left.set_title("an unlimited channel")
    right.set_title("the paper mission")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _axis(ax: Any, rows: list[dict[str, Any]], line: str, x: str, label: str) -> None:
    """One line of the stream per value of `line`, over `x` (its unbounded value drawn at the
    right, at twice the largest bounded one), and the ratio filter's, dashed."""
    bounded = [float(r[x]) for r in rows if not isinstance(r[x], str)]
    top = 2 * max(bounded)
    for key in dict.fromkeys(r[line] for r in rows):
        mine = [r for r in rows if r[line] == key]
        xs = [top if isinstance(r[x], str) else float(r[x]) for r in mine]
        ax.plot(xs, [r["stream_over_centre_end"] for r in mine], "o-", label=f"stream, {key}")
        ax.plot(xs, [r["ratio_over_centre_end"] for r in mine], "--", label=f"ratio, {key}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(f"{label}; unbounded at the right")
    ax.set_ylabel("map RMSE over the centre's, at the end")
    ax.axhline(1.0, color="grey", linewidth=0.5)
    ax.legend(fontsize=7)
