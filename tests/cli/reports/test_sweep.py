"""What `coopsense sweep` writes and prints, from a sweep's outcomes."""

from __future__ import annotations

import csv
import io
from pathlib import Path

from rich.console import Console

from coopsense.cli.reports.sweep import print_summary, summary_json, write_outputs
from coopsense.cli.reports.sweep_figures import figure_name
from coopsense.cli.sweep.driver import SweepRun
from coopsense.cli.sweep.grid import plan_missions
from coopsense.cli.sweep.mission import Outcome
from tests.cli.sweep.conftest import tiny_plan

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def made_up_run(*sets: str, seeds: int = 3, failing: tuple[int, ...] = ()) -> SweepRun:
    plan = tiny_plan(*sets, seeds=seeds)
    missions = plan_missions(plan)
    outcomes = {}
    for m in missions:
        if m.index in failing:
            outcomes[m.index] = Outcome(m.index, 0.1, error="SystemExit: 3")
            continue
        ratio = 1.0 + 0.01 * m.seed + 0.1 * m.point
        maps: dict[str, dict[str, float | None]] = {
            "stream": {"rmse": 0.1 * ratio, "rmse_ratio": ratio, "disagreement": 0.01},
            "design2-weighted": {"rmse": 0.9, "rmse_ratio": 9.0 + m.seed, "disagreement": 1.0},
            "centralized": {"rmse": 0.1, "rmse_ratio": 1.0, "disagreement": 0.0},
        }
        flock: dict[str, float | None] = {"min_distance": 0.5, "largest_component": 1.0}
        outcomes[m.index] = Outcome(m.index, 0.2, maps, flock)
    return SweepRun(plan, missions, outcomes, ran=len(outcomes))


def test_outputs_hold_the_tables_the_summary_and_a_figure_per_swept_field(
    tmp_path: Path,
) -> None:
    run = made_up_run("radio.loss=0,0.3", "sensors.count=3,4", "consensus.iterations=5")
    written = write_outputs(tmp_path, run)
    names = {p.name for p in written}
    assert names == {
        "missions.csv",
        "summary.csv",
        "summary.md",
        figure_name("radio.loss"),
        figure_name("sensors.count"),
    }  # consensus.iterations takes one value: no figure of it
    assert figure_name("radio.loss") == "sweep_radio_loss.png"
    for name in names:
        if name.endswith(".png"):
            data = (tmp_path / name).read_bytes()
            assert data.startswith(PNG_MAGIC)
            assert len(data) > 20_000, name  # panels with lines, not an empty canvas
    tidy = list(csv.DictReader(io.StringIO((tmp_path / "missions.csv").read_text())))
    assert len(tidy) == 4 * 3 * 3  # 4 points, 3 seeds, 3 maps
    summary = list(csv.DictReader(io.StringIO((tmp_path / "summary.csv").read_text())))
    assert len(summary) == 4 * (3 * 3 + 2)  # per point: 3 maps x 3 measures, 2 of the flock
    md = (tmp_path / "summary.md").read_text()
    assert md.startswith("# coopsense sweep: scenario `tiny`")
    assert "| 0.3 | 4 | 5 | stream | 3 | 1.31 |" in md


def test_a_sweep_of_seeds_alone_draws_the_maps(tmp_path: Path) -> None:
    written = write_outputs(tmp_path, made_up_run(seeds=4))
    assert "sweep_maps.png" in {p.name for p in written}


def test_failed_missions_are_named_and_left_out_of_the_means(tmp_path: Path) -> None:
    run = made_up_run("radio.loss=0,0.3", failing=(4,))
    write_outputs(tmp_path, run)
    md = (tmp_path / "summary.md").read_text()
    assert "- mission 4 (radio.loss=0.3, seed 1): SystemExit: 3" in md
    assert "| 0.3 | stream | 2 |" in md  # two seeds of three
    report = summary_json(run, tmp_path)
    assert report["failed"] == [
        {"mission": "mission 4 (radio.loss=0.3, seed 1)", "error": "SystemExit: 3"}
    ]
    assert report["finished"] == 6


def test_the_terminal_table_fits_80_columns(tmp_path: Path) -> None:
    run = made_up_run("radio.loss=0,0.3", "sensors.count=3,4")
    buffer = io.StringIO()
    print_summary(run, Console(file=buffer, width=80), tmp_path, 1.25)
    lines = buffer.getvalue().splitlines()
    assert max(len(line) for line in lines) <= 80
    header = next(k for k, line in enumerate(lines) if "radio.loss" in line)
    assert "sensors.count" in lines[header]  # one table, not a table per row
    assert sum("design2-weighted" in line for line in lines) == 4
    said = " ".join(buffer.getvalue().split())
    assert "12 of 12 missions finished (12 run now in 1.2 s, 0 failed);" in said
