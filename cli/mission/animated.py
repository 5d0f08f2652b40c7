"""What a mission's animation shows: whose map, and at which ticks.

One place for `coopsense run` (whose orchestrator takes every sensor's maps at these ticks),
the recorder (which records the shown sensor's map at the same ticks, for a replay's
animation) and the report that draws them (`cli.reports.run_report`). Light on purpose: the
world process imports it, and no plotting library.
"""

from __future__ import annotations

import numpy as np

from coopsense.agents.coverage import mission_ticks
from coopsense.cli.mission.paper import SHOWN_SENSOR
from coopsense.protocol.scenario import Scenario

__all__ = ["FRAMES", "SHOWN_SENSOR", "animation_ticks", "frame_ticks"]

FRAMES = 40  # pictures in an animation


def frame_ticks(ticks: int, count: int = FRAMES) -> list[int]:
    """`count` (default FRAMES) ticks spread evenly over a mission of `ticks`, the last one
    `ticks` itself, none 0 (the map is empty then); fewer when the mission is shorter."""
    if ticks < 1 or count < 1:
        return []
    spread = np.rint(np.linspace(ticks / count, ticks, count)).astype(int)
    return sorted({int(t) for t in spread if t >= 1})


def animation_ticks(scenario: Scenario) -> list[int]:
    """The ticks at which a run takes the maps its animation shows: `frame_ticks` of the
    mission but the last, whose picture is the final map."""
    return frame_ticks(mission_ticks(scenario))[:-1]
