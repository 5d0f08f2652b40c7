"""cli/reports/user_filters.py, through `coopsense run` as a user runs it: a user filter's row
in the summary, and in metrics.json its failures and its distance from the reference."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from coopsense.cli.app import app
from coopsense.protocol.bus import free_tcp_endpoint

EXAMPLE = Path(__file__).resolve().parents[3] / "examples" / "gossip_filter.py"
# fails from tick 3 on: every frame of sensor 0 has a NaN, sensor 1 raises in receive
FLAKY = """
import numpy as np
from coopsense import SensorFilter

class Flaky(SensorFilter):
    ARRAYS = {"v": 1}
    def sense(self, tick, cells, values, variances):
        self.tick = tick
    def frame(self, tick, round_):
        bad = self.sensor_id == 0 and tick >= 3
        return np.array([0]), {"v": np.array([np.nan if bad else 1.0])}
    def receive(self, sender, cells, arrays):
        if self.sensor_id == 1 and self.tick >= 3:
            raise RuntimeError("boom")
    def estimate(self):
        return np.zeros(self.n_cells), np.ones(self.n_cells)
"""


@pytest.mark.slow
def test_run_reports_a_user_filter_beside_centralized_and_how_far_it_is_from_the_reference(
    tmp_path: Path,
) -> None:
    flaky = tmp_path / "flaky.py"
    flaky.write_text(FLAKY)
    scenario = tmp_path / "small.json"
    scenario.write_text(json.dumps({"seed": 2, "ticks": 12, "sensors": {"count": 4}}))
    out = tmp_path / "out"
    args = ["run", "--listen", free_tcp_endpoint(), "--scenario", str(scenario), "--out", str(out)]
    args += ["--filter", f"{EXAMPLE}:Gossip", "--filter", f"{flaky}:Flaky", "--loss", "0.2"]
    result = CliRunner().invoke(app, [*args, "--swarm", "userfilters"])
    assert result.exit_code == 0, result.output
    assert "user filter Gossip: max |reference - emulator| 0; no failures" in result.stdout
    saved = json.loads((out / "metrics.json").read_text())
    assert set(saved["variants"]) == {"stream", "Gossip", "Flaky", "centralized"}
    gossip, flaky_said = saved["user_filters"]["Gossip"], saved["user_filters"]["Flaky"]
    assert gossip["reference_max_difference"] == 0.0
    assert gossip["failures"] == dict.fromkeys(
        ["user-filter-error", "user-frame-invalid", "user-frame-rejected"], 0
    )
    # 9 ticks x 5 rounds of sensor 0's frames refused; sensor 1's receives that raised
    assert flaky_said["failures"]["user-frame-invalid"] == 9 * 5
    assert flaky_said["failures"]["user-filter-error"] > 0
    assert flaky_said["reference_max_difference"] == 0.0
    with np.load(out / "maps.npz") as maps:
        assert not np.isnan(maps["Gossip"]).all()
        assert np.isfinite(maps["stream"]).any()  # the built-in filter went on
