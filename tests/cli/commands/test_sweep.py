"""`coopsense sweep`: bad input is one line before anything runs; Ctrl-C keeps what finished
and --resume runs the rest, to the very table an uninterrupted sweep gives."""

from __future__ import annotations

import csv
import io
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner, Result

from coopsense.cli.app import app
from coopsense.cli.reports.sweep import write_outputs
from coopsense.cli.sweep.driver import run_sweep
from coopsense.cli.sweep.grid import Plan, parse_set
from coopsense.cli.sweep.local import in_process
from coopsense.cli.sweep.store import JOURNAL, TABLE
from coopsense.protocol.scenario import Scenario
from tests.cli.sweep.conftest import TINY

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def sweep(*args: str) -> Result:
    return CliRunner().invoke(app, ["sweep", *args])


@pytest.fixture
def tiny_file(tmp_path: Path) -> Path:
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(TINY), encoding="utf-8")
    return path


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["--set", "sensors.cout=10"],
            "--set sensors.cout=10: sensors has no field cout (did you mean sensors.count?)",
        ),
        (
            ["--set", "sensors.count=10,0"],
            "--set sensors.count=10,0: 0: Input should be greater than or equal to 1",
        ),
        (
            ["--set", "radio.loss=0,2"],
            "--set radio.loss=0,2: 2: Input should be less than or equal to 1",
        ),
        (["--set", "radio.loss"], "--set radio.loss: write FIELD=VALUE,VALUE,..."),
        (["--set", "seed=1,2"], "--set seed=1,2: the seeds are --seeds N"),
        (
            ["--set", "radio.loss=0", "--set", "radio.loss=0.1"],
            "--set radio.loss=0.1: radio.loss is swept already (--set radio.loss=0)",
        ),
        (["--maps", "bogus"], "--maps bogus: name stream, ratio, design1, design2"),
        (
            ["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"],
            "--workers: the cluster's workers are the scheduler's",
        ),
        (["--resume"], "--resume: "),
    ],
)
def test_bad_input_is_one_line_and_nothing_runs(
    tmp_path: Path, args: list[str], message: str
) -> None:
    out = tmp_path / "out"
    result = sweep(*args, "--out", str(out))
    assert result.exit_code == 2, result.output
    assert result.stderr.startswith(f"coopsense: {message}")
    assert result.stderr.count("\n") == 1
    assert not out.exists()  # nothing ran, nothing was written


def test_a_sweep_file_gives_the_plan_and_its_errors_name_it(
    tmp_path: Path, tiny_file: Path
) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('scenario = "tiny.json"\nseeds = 2\n[set]\nsensors.count = [3, 0]\n')
    result = sweep(str(bad), "--out", str(tmp_path / "out"))
    assert result.exit_code == 2
    assert result.stderr == (
        f"coopsense: sweep file {bad}: set.sensors.count: 0: Input should be greater than or "
        "equal to 1\n"
    )
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("seed = 3\n")
    result = sweep(str(unknown), "--out", str(tmp_path / "out"))
    assert result.exit_code == 2
    assert result.stderr.startswith(f"coopsense: sweep file {unknown}: seed: Extra inputs")
    both = tmp_path / "both.toml"
    both.write_text('[set]\n"radio.loss" = [0, 0.1]\n')
    result = sweep(str(both), "--set", "radio.loss=0.2", "--out", str(tmp_path / "out"))
    assert result.exit_code == 2
    assert "radio.loss is swept already (sweep file" in result.stderr


def journal_lines(out: Path) -> int:
    path = out / JOURNAL
    return len(path.read_text(encoding="utf-8").splitlines()) if path.exists() else 0


def without_seconds(text: str) -> list[dict[str, str]]:
    return [
        {k: v for k, v in r.items() if k != "seconds"} for r in csv.DictReader(io.StringIO(text))
    ]


@pytest.mark.slow
def test_ctrl_c_keeps_what_finished_and_resume_runs_the_rest(tmp_path: Path) -> None:
    """Costs about 5 s on an idle machine (up to 20 s at load 11): a `coopsense sweep`
    process and a resumed sweep here, a worker each, 6 small missions, and again here."""
    longer = {**TINY, "ticks": 30, "sensors": {"count": 6, "start_corner": [-3, -3]}}
    scenario = tmp_path / "longer.json"
    scenario.write_text(json.dumps(longer), encoding="utf-8")
    out = tmp_path / "out"
    command = [sys.executable, "-m", "coopsense", "sweep", "--scenario", str(scenario)]
    plan_args = ["--set", "radio.loss=0,0.3", "--seeds", "3", "--maps", "stream,ratio"]
    proc = subprocess.Popen(
        [*command, *plan_args, "--workers", "1", "--out", str(out), "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60
        while journal_lines(out) < 1 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert journal_lines(out) >= 1, "no mission finished"
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    kept = journal_lines(out)
    assert 1 <= kept < 6, f"the interrupt came too late to test anything: {err}"
    assert f"coopsense: interrupted: {kept} of 6 missions finished, kept in {out}" in err, err
    assert not list(out.glob("*.png"))  # no figures of half a sweep

    resumed = sweep("--out", str(out), "--resume", "--json", "--workers", "1")
    assert resumed.exit_code == 0, resumed.output
    report = json.loads(resumed.stdout)
    assert (report["missions"], report["finished"], report["ran"]) == (6, 6, 6 - kept)
    assert (out / "sweep_radio_loss.png").read_bytes().startswith(PNG_MAGIC)
    assert (out / "summary.md").read_text(encoding="utf-8").startswith("# coopsense sweep")

    # the very table of the same sweep run whole, here
    plan = Plan(
        Scenario.model_validate(longer),
        (parse_set("radio.loss=0,0.3"),),
        seeds=(0, 1, 2),
        filters=("stream", "ratio"),
    )
    whole = run_sweep(plan, tmp_path / "whole", in_process)
    write_outputs(tmp_path / "whole", whole, figures=False)
    ours = (out / TABLE).read_text(encoding="utf-8")
    assert without_seconds(ours) == without_seconds((tmp_path / "whole" / TABLE).read_text())
    assert len(without_seconds(ours)) == 6 * 4
