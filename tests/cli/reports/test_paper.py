"""cli/reports/paper.py: the paper's figures, with a user filter's map beside ours."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from coopsense.broker_sim.reference import run_reference
from coopsense.cli.mission.paper import SHOWN_SENSOR
from coopsense.cli.reports import figures, paper
from coopsense.protocol.scenario import Scenario

GOSSIP = Path(__file__).resolve().parents[3] / "examples" / "gossip_filter.py"


def test_a_user_filters_map_is_compared_beside_ours_in_figs_5_7_and_8(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sc = Scenario.model_validate(
        {
            "ticks": 20,
            "sensors": {"count": 6},
            "consensus": {"maps": "all", "user_filters": [f"{GOSSIP}:Gossip"]},
        }
    )
    result = run_reference(sc)
    shown: dict[str, dict[str, Any]] = {}

    def keep(name: str) -> Any:
        def draw(path: Path, grid: Any, truth: Any, maps: dict[str, Any], **_: Any) -> list[Path]:
            shown[name] = maps
            return [path]

        return draw

    for name in ("truth_and_maps", "error_profiles", "error_surfaces"):
        monkeypatch.setattr(figures, name, keep(name))
    paper._write_mission_figures(tmp_path, result, [])
    label = f"Gossip (your filter), sensor {SHOWN_SENSOR}"
    for name, maps in shown.items():
        assert label in maps, name
        mine = result.maps["Gossip"][SHOWN_SENSOR]
        assert np.array_equal(maps[label], mine, equal_nan=True)
    assert set(shown) == {"truth_and_maps", "error_profiles", "error_surfaces"}
