"""`coopsense reproduce` end to end on a small scenario, and its fig-4 consensus demo."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import Any

import pytest
import typer
from rich.console import Console
from typer.testing import CliRunner, Result

from coopsense.agents.fusion import STREAM, VARIANTS
from coopsense.cli.commands.reproduce import register
from coopsense.cli.reports.paper import FIGURE_NAMES, print_summary
from coopsense.protocol.scenario import Scenario

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

# 10 sensors on a 13 x 13 grid over [-3, 3]^2: two sweep lines at y = -1.5 and 1.5 (180 ticks
# of path), then the leader holds still; 250 ticks leave some after the first 100.
SMALL = {
    "name": "small",
    "ticks": 250,
    "grid": {"x_min": -3, "x_max": 3, "y_min": -3, "y_max": 3, "cells_x": 13, "cells_y": 13},
    "sensors": {"count": 10, "start_corner": [-3, -3]},
    "coverage": {"line_spacing": 3.0, "settle_ticks": 10},
}


def make_app() -> typer.Typer:
    """The command on an app of its own. The callback keeps typer from collapsing a one-command
    app into that command, so `reproduce` is a subcommand here as in `coopsense`."""
    app = typer.Typer(add_completion=False)

    @app.callback()
    def root() -> None:
        """coopsense (test)."""

    register(app)
    return app


def invoke(*args: str) -> Result:
    return CliRunner().invoke(make_app(), ["reproduce", *args])


@pytest.fixture(scope="module")
def small_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Result, Path]:
    root = tmp_path_factory.mktemp("reproduce")
    scenario_file = root / "small.json"
    scenario_file.write_text(json.dumps(SMALL), encoding="utf-8")
    out = root / "out"
    # --seeds 2: the claims over the scenario's seed and the next (run in a worker process)
    args = ("--scenario", str(scenario_file), "--seeds", "2", "--workers", "1")
    result = invoke("--out", str(out), *args, "--json", "--quiet")
    return result, out


def _finite_numbers(x: Any) -> list[float]:
    """Every number in a JSON value (bools aside); fails on anything not finite."""
    if isinstance(x, dict):
        return [v for item in x.values() for v in _finite_numbers(item)]
    if isinstance(x, list):
        return [v for item in x for v in _finite_numbers(item)]
    if isinstance(x, int | float) and not isinstance(x, bool):
        assert math.isfinite(x)
        return [float(x)]
    return []


@pytest.mark.slow
def test_small_scenario_succeeds_and_prints_only_json(small_run: tuple[Result, Path]) -> None:
    result, out = small_run
    assert result.exit_code == 0, result.output
    printed = json.loads(result.stdout)
    on_disk = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert printed == on_disk
    assert on_disk["scenario"]["name"] == "small"
    assert on_disk["scenario"]["ticks"] == 250
    assert on_disk["scenario"]["cells"] == 169


@pytest.mark.slow
def test_writes_every_figure_as_png(small_run: tuple[Result, Path]) -> None:
    _, out = small_run
    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert sorted(metrics["figures"]) == sorted(FIGURE_NAMES.values())
    for name in FIGURE_NAMES.values():
        data = (out / name).read_bytes()
        assert data.startswith(PNG_MAGIC), name
        assert len(data) > 5000, name  # a real picture, not an empty canvas
    assert (out / "summary.md").read_text(encoding="utf-8").startswith("# coopsense reproduce")


@pytest.mark.slow
def test_metrics_hold_every_variant_with_finite_numbers(small_run: tuple[Result, Path]) -> None:
    _, out = small_run
    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    variants = metrics["variants"]
    assert set(variants) == {*VARIANTS, STREAM, "centralized"}
    for name, stats in variants.items():
        for key, value in stats.items():
            assert isinstance(value, float | int), (name, key, value)
            assert math.isfinite(value), (name, key)
    central = variants["centralized"]
    assert central["rmse_ratio_mean"] == pytest.approx(1.0)
    assert 0 < central["rmse_mean"] < 0.1
    for name in VARIANTS:
        stats = variants[name]
        assert stats["rmse_ratio_mean"] == pytest.approx(stats["rmse_mean"] / central["rmse_mean"])
        assert stats["rmse_mean"] <= stats["rmse_worst"]
        assert stats["max_error_mean"] <= stats["max_error_worst"]
    swarm = metrics["swarm"]
    assert swarm["coverage"] == 1.0
    assert swarm["min_largest_component_fraction"] == 1.0
    assert swarm["min_inter_sensor_distance"] > Scenario().collision_distance
    assert swarm["max_tracking_error_after_100_ticks"] is not None
    assert len(_finite_numbers(metrics)) > 100


@pytest.mark.slow
def test_fig4_table_is_in_the_metrics(small_run: tuple[Result, Path]) -> None:
    _, out = small_run
    fig4 = json.loads((out / "metrics.json").read_text(encoding="utf-8"))["fig4"]
    iterations = fig4["iterations_to_converge"]
    assert set(iterations) == {"design1", "design2", "ratio"}
    assert all(isinstance(v, int) and v > 0 for v in iterations.values())
    assert fig4["limits"]["ratio"] == pytest.approx(fig4["weighted_average_eq8"])
    assert fig4["limits"]["design1"] == pytest.approx(fig4["plain_average"])


@pytest.mark.slow
def test_summary_table_names_every_variant(small_run: tuple[Result, Path]) -> None:
    _, out = small_run
    report = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    buffer = io.StringIO()
    print_summary(report, Console(file=buffer, width=100))
    text = buffer.getvalue()
    for name in (*VARIANTS, "centralized", "design1", "coverage"):
        assert name in text


@pytest.mark.slow
def test_seeds_put_an_interval_and_a_verdict_on_every_claim(
    small_run: tuple[Result, Path],
) -> None:
    """--seeds 2 costs the fixture one more small mission, in a worker (about 2 s)."""
    _, out = small_run
    report = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    claims = report["claims"]
    assert claims["seeds"] == [0, 1]
    assert claims["failed"] == []
    by_claim = {c["claim"]: c for c in claims["claims"]}
    variants, fig4 = report["variants"], report["fig4"]["iterations_to_converge"]
    # the first seed's values are the figures' mission's, measured as the tables measure them
    faster = by_claim["design 2 converges faster than design 1 (fig 4)"]
    assert faster["values"][0] == fig4["design1"] - fig4["design2"]
    for f in ("design1", "design2", "ratio"):
        paired = by_claim[f"{f}: the weighted update (eqs 28-30) against the normal average"]
        weighted, normal = variants[f"{f}-weighted"], variants[f"{f}-normal"]
        assert paired["values"][0] == weighted["rmse_ratio_mean"] - normal["rmse_ratio_mean"]
    for name in (*VARIANTS, STREAM):
        against = by_claim[f"{name}: its RMSE against the centre's"]
        assert against["values"][0] == variants[name]["rmse_ratio_mean"]
        assert against["values"][1] != against["values"][0]  # the second seed is its own
    for claim in claims["claims"]:
        a, b = claim["values"]
        assert claim["mean"] == pytest.approx((a + b) / 2)
        # two seeds: mean +- t(1) |a - b| / 2, t(1) = 12.706 (the published value)
        assert claim["ci95_high"] - claim["mean"] == pytest.approx(12.706 * abs(a - b) / 2, 1e-4)
        side = claim["ci95_low"] > (1 if "centre" in claim["claim"] else 0)
        settled = claim["verdict"].startswith("settled")
        assert settled == (side or claim["ci95_high"] < (1 if "centre" in claim["claim"] else 0))
    md = (out / "summary.md").read_text(encoding="utf-8")
    assert "## The claims over 2 seeds (0-1)" in md
    assert md.count("| design2: the weighted update") == 1


def test_bad_scenario_exits_2_naming_the_field(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**SMALL, "consensus": {"c2w": 0.01}}), encoding="utf-8")
    out = tmp_path / "out"
    result = invoke("--out", str(out), "--scenario", str(bad))
    assert result.exit_code == 2
    assert "consensus.c2w" in result.stderr
    assert "bound (24)" in result.stderr
    assert not out.exists()


def test_seeds_past_the_largest_seed_exit_2_before_anything_runs(tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = invoke("--out", str(out), "--seed", str(2**63 - 2), "--seeds", "3")
    assert result.exit_code == 2
    assert result.stderr.startswith("coopsense: --seeds 3: from seed 9223372036854775806")
    assert not out.exists()


def test_missing_scenario_file_exits_2(tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = invoke("--out", str(out), "--scenario", str(tmp_path / "nope.toml"))
    assert result.exit_code == 2
    assert "cannot read scenario file" in result.stderr
    assert not out.exists()
