"""A Foxglove layout for a swarm's channels, live (`coopsense view`) or recorded (`--record`): the
same topics either way (`broker_sim.foxglove_view`).

Five panels: three 3D panels over the sensors, their links and the leader, each with one map
(the shown sensor's, the fusion centre's, the true field), coloured alike on the true field's
range (turbo; NaN cells, where nothing is known, left out); a Table of what `watch` shows, per
sensor; and the Parameters panel, where the shown sensor (`agent`) and map (`variant`) are
chosen live. Topics carry the swarm's name, so a layout is made for one swarm
(`coopsense view --write-layout FILE --swarm NAME`); docs/foxglove/coopsense.json is the one
for swarm `default` and the paper scenario.
"""

from __future__ import annotations

from typing import Any

from coopsense.broker_sim import foxglove_view as fv
from coopsense.broker_sim.field import cell_centres, field_values
from coopsense.protocol.keys import Keys
from coopsense.protocol.scenario import Scenario

_SCENES = (fv.SENSORS, fv.LINKS, fv.LEADER)


def _map_panel(
    keys: Keys, grid_topic: str, low: float, high: float, scenario: Scenario
) -> dict[str, Any]:
    """A 3D panel seen from above the area's centre: the scenes and one map."""
    g = scenario.grid
    span = max(g.x_max - g.x_min, g.y_max - g.y_min)
    centre = [(g.x_min + g.x_max) / 2, (g.y_min + g.y_max) / 2, 0]
    topics: dict[str, Any] = {f"{keys.prefix}/{t}": {"visible": True} for t in _SCENES}
    topics[f"{keys.prefix}/{grid_topic}"] = {
        "visible": True,
        "colorMode": "colormap",
        "colorMap": "turbo",
        "colorField": "value",
        "minValue": low,
        "maxValue": high,
        "explicitAlpha": 1,
    }
    return {
        "followTf": fv.FRAME,
        "followMode": "follow-none",
        "cameraState": {
            "perspective": False,
            "distance": 1.5 * span,
            "phi": 0,
            "thetaOffset": 0,
            "target": [0, 0, 0],
            "targetOffset": centre,
            "targetOrientation": [0, 0, 0, 1],
            "fovy": 45,
            "near": 0.5,
            "far": 5000,
        },
        "topics": topics,
        "layers": {"grid": {"visible": False, "layerId": "foxglove.Grid"}},
    }


def layout(swarm: str, scenario: Scenario) -> dict[str, Any]:
    """The layout of swarm `swarm`'s channels, its maps coloured on `scenario`'s field range."""
    keys = Keys(swarm)
    truth = field_values(scenario.field, cell_centres(scenario.grid))
    low, high = float(truth.min()), float(truth.max())
    counters = f'"{keys.prefix}/{fv.COUNTERS}".sensors'  # quoted: the topic holds slashes
    panels = {
        "3D!shown": _map_panel(keys, fv.SHOWN, low, high, scenario),
        "3D!centralized": _map_panel(keys, fv.CENTRALIZED, low, high, scenario),
        "3D!truth": _map_panel(keys, fv.TRUTH, low, high, scenario),
        "Table!counters": {"topicPath": counters},
        "Parameters!choice": {"title": "Shown sensor (agent) and map (variant)"},
    }
    return {
        "configById": panels,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": {
            "direction": "row",
            "splitPercentage": 60,
            "first": {"direction": "column", "first": "3D!shown", "second": "3D!centralized"},
            "second": {
                "direction": "column",
                "splitPercentage": 40,
                "first": "3D!truth",
                "second": {
                    "direction": "column",
                    "splitPercentage": 70,
                    "first": "Table!counters",
                    "second": "Parameters!choice",
                },
            },
        },
    }
