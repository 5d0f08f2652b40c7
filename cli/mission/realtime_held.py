"""Whether real time held, by one rule: `coopsense run` warns by it, `bench realtime` judges by it.

A real-time mission holds the wall clock when fewer than 1% of the frames came too late for
their round and fewer than 1% of the sensors' phases overran (`EmulatorResult.realtime`): a
late frame is kept out of the per-tick filters and credited later by the streaming filter, an
overrun phase is a process too busy to keep its schedule, and either makes the maps worse
than the same mission in lockstep without saying so. A skipped tick (a process so far behind
that it ran only the newest) is named too.
"""

from __future__ import annotations

LATE_LIMIT = 0.01  # the share of frames late for their round that still holds
OVERRUN_LIMIT = 0.01  # the share of phases that overran that still holds


def shortfalls(realtime: dict[str, float]) -> list[str]:
    """What of real time did not hold, each part named with its figure and its metric."""
    late = realtime.get("late_frame_fraction", 0.0)
    overrun = realtime.get("phase_overrun_fraction", 0.0)
    skipped = realtime.get("skipped_tick_fraction", 0.0)
    said = []
    if late >= LATE_LIMIT:
        said.append(f"{100 * late:.1f}% of frames came too late for their round "
                    "(realtime.late_frame_fraction)")  # fmt: skip
    if overrun >= OVERRUN_LIMIT:
        said.append(f"{100 * overrun:.1f}% of phases overran (realtime.phase_overrun_fraction)")
    if skipped > 0:
        said.append(f"{100 * skipped:.1f}% of ticks were skipped to catch up "
                    "(realtime.skipped_tick_fraction)")  # fmt: skip
    return said


def warning(realtime: dict[str, float]) -> str | None:
    """The run's warning when real time did not hold, with what to try; None when it held."""
    parts = shortfalls(realtime)
    if not parts:
        return None
    return (
        "real time did not hold: " + "; ".join(parts) + ". The maps are worse than in "
        "lockstep: try fewer sensors per process (more --procs, on a machine with cores to "
        "spare), fewer sensors, or a lower --tick-rate"
    )
