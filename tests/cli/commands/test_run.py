"""`coopsense run` end to end, as a user runs it: outputs, bad input, Ctrl-C (a Stop sent by
another tool: tests/test_readme.py, which puts the README's own)."""

import asyncio
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image, ImageSequence
from typer.testing import CliRunner

from coopsense.agents.fusion import MAPS
from coopsense.cli.app import app
from coopsense.cli.mission.animated import frame_ticks
from coopsense.cli.reports.run_report import warnings_of
from coopsense.protocol.bus import Bus, BusConfig, BusError, free_tcp_endpoint
from coopsense.protocol.keys import Keys
from tests.processes import world_at

SMALL = {"seed": 1, "ticks": 30, "sensors": {"count": 6}}


def workers_of(swarm: str) -> list[str]:
    """Pids of the `coopsense world` and `coopsense agents` processes of a swarm."""
    out = subprocess.run(
        ["pgrep", "-f", "--", f"-m coopsense (world|agents) .*--swarm {swarm}"],
        capture_output=True,
        text=True,
        check=False,
    )
    return out.stdout.split()


@pytest.mark.slow
def test_run_writes_its_summary_figures_and_maps(tmp_path: Path) -> None:
    scenario = tmp_path / "small.json"
    scenario.write_text(json.dumps(SMALL))
    out = tmp_path / "out"
    listen = free_tcp_endpoint()
    result = CliRunner().invoke(
        app,
        [
            "run",
            "--listen",
            listen,
            "--scenario",
            str(scenario),
            "--out",
            str(out),
            "--json",
            "--procs",
            "2",
            "--swarm",
            "e2e",
            "--loss",
            "0.2",
            "--maps",
            "all",
            "--channel-capacity",
            "200000",  # 3.3 kB a phase: less than a receiver hears of frames of a few kB
            "--frame-bytes",
            "700",  # less than a frame of 6 sensors' maps at their start
        ],
    )
    assert result.exit_code == 0, result.output
    # where a second terminal can attach, on stderr: stdout is the JSON summary
    assert f"router on {listen}, swarm e2e: attach with `coopsense watch -e {listen}" in (
        result.stderr
    )
    printed = json.loads(result.stdout)
    saved = json.loads((out / "metrics.json").read_text())
    assert printed["variants"] == saved["variants"]
    assert set(saved["variants"]) == {*MAPS, "centralized"}
    # lockstep: nothing late, no phase overran, no tick skipped; the traffic was counted
    assert saved["realtime"] == dict.fromkeys(
        ["late_frame_fraction", "phase_overrun_fraction", "skipped_tick_fraction"], 0.0
    )
    assert saved["traffic"]["frames_per_tick"] == 6 * (5 + 1)  # 6 sensors, a beacon, 5 rounds
    assert saved["traffic"]["bytes_per_tick"] > 0
    assert saved["scenario"]["ticks"] == 30
    assert saved["radio"]["frames_delivered"] > 0
    assert saved["radio"]["frames_dropped"] > 0
    assert saved["radio"]["frames_lost_to_channel"] > 0
    assert saved["frame_budget"]["frame_bytes"] == 700
    assert saved["frame_budget"]["frames_cut"] > 0
    traffic = saved["traffic"]
    parts = ("sensor_bytes_per_tick", "radio_bytes_per_tick", "world_bytes_per_tick")
    assert sum(traffic[k] for k in parts) == pytest.approx(traffic["bytes_per_tick"])
    assert saved["ticks_per_second"] > 0
    assert 0 < saved["swarm"]["coverage"] <= 1
    # the figures, each a PNG (what they draw is read back in tests/cli/reports/test_figures.py)
    figures = ["truth_and_maps.png", "error.png", "confidence.png", "trajectories.png"]
    assert saved["figures"] == figures
    for name in figures:
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    assert saved["animation"] == "flock.gif"  # by default: the flock building its map
    with Image.open(out / "flock.gif") as gif:
        assert 1 < sum(1 for _ in ImageSequence.Iterator(gif)) <= len(frame_ticks(30))
    with np.load(out / "maps.npz") as saved_maps:
        assert set(saved_maps.files) == {*MAPS, "centralized", "trajectory"}  # the maps' names
    assert saved["faults"] == []
    assert saved["warnings"] == [
        w for w in saved["warnings"] if w.startswith("the flock split")
    ]  # all 6 sensors built maps to the end
    assert workers_of("e2e") == []


@pytest.mark.slow
def test_no_animation_writes_no_gif(tmp_path: Path) -> None:
    scenario = tmp_path / "small.json"
    scenario.write_text(json.dumps(SMALL))
    out = tmp_path / "out"
    args = ["run", "--scenario", str(scenario), "--out", str(out), "--json", "--no-animation"]
    result = CliRunner().invoke(app, [*args, "--swarm", "e2e-still"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["animation"] is None
    assert (out / "metrics.json").exists()
    assert not (out / "flock.gif").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--sensors", "0"], "--sensors 0: Input should be greater than or equal to 1"),
        (["--loss", "1.5"], "--loss 1.5: Input should be less than or equal to 1"),
        (["--channel-capacity", "-5"], "--channel-capacity -5.0: Input should be greater than 0"),
        (["--channel-capacity", "inf"], "--channel-capacity inf: Input should be a finite number"),
        (["--frame-bytes", "100"], "--frame-bytes 100: Input should be greater than or equal to"),
        (["--swarm", "a/b"], "swarm name"),
        (["--scenario", "/nonexistent.toml"], "cannot read"),
        (["--filter", "nocolon"], "--filter 'nocolon': neither path.py:ClassName nor"),
        (["--filter", "gone.py:X"], "--filter 'gone.py:X': no such file gone.py"),
        (["--filter", "a.py:stream"], "--filter a.py:stream: "),
        (["--variant", "ratio"], "--variant ratio: default_variant ratio is not among the maps"),
        (["--maps", "ratio", "--variant", "stream"], "--variant stream: default_variant stream"),
    ],
)
def test_bad_input_exits_2_with_a_clear_message(args: list[str], message: str) -> None:
    result = CliRunner().invoke(app, ["run", *args])
    assert result.exit_code == 2
    assert result.stderr.startswith("coopsense: ")
    assert message in result.stderr
    assert result.stderr.count("\n") == 1


async def mission_at(endpoint: str, swarm: str, tick: int) -> None:
    """Wait (at most 60 s) for the world of the mission on `endpoint` at `tick`."""
    async with asyncio.timeout(60):
        while True:  # the router may not be up yet
            try:
                bus = await Bus.open(BusConfig(mode="client", connect=[endpoint]))
            except BusError:
                await asyncio.sleep(0.1)
                continue
            async with bus:
                await world_at(bus.subscribe(Keys(swarm).world_state), tick)
                return


@pytest.mark.slow
def test_ctrl_c_stops_every_worker_and_exits_130(tmp_path: Path) -> None:
    scenario = tmp_path / "long.json"
    scenario.write_text(json.dumps({**SMALL, "ticks": 100_000}))
    listen = free_tcp_endpoint()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "coopsense",
            "run",
            "--scenario",
            str(scenario),
            "--out",
            str(tmp_path / "out"),
            "--swarm",
            "ctrlc",
            "--procs",  # the world and two sensor workers, whatever the machine's cores
            "2",
            "--listen",
            listen,
            "--quiet",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        asyncio.run(mission_at(listen, "ctrlc", 5))  # the mission under way, then Ctrl-C
        assert len(workers_of("ctrlc")) == 3
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:  # the test failed first: the run still stops its workers
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    assert proc.returncode == 130, err
    deadline = time.monotonic() + 10
    while workers_of("ctrlc") and time.monotonic() < deadline:
        time.sleep(0.1)
    assert workers_of("ctrlc") == [], "a worker outlived the interrupted run"


def test_warnings_name_the_split_and_the_sensors_gone_with_their_ticks() -> None:
    largest = [1.0, 1.0, 0.5, 1 / 3, 1.0]
    faults = [{"kind": "gone", "tick": 3, "wall": 0.5, "sensors": [2]}]
    said = warnings_of(6, [0, 1, 3, 4, 5], faults, largest)
    assert said == [
        "the flock split: from tick 2 on 2 of 5 ticks, its largest connected component fell "
        "to 0.33 of the sensors at tick 3 (swarm.min_largest_component_fraction)",
        "maps built by 5 of the 6 sensors that started: gone 2 at tick 3 "
        "(scenario.sensors, alive at the end)",
    ]
    assert warnings_of(6, list(range(6)), [], [1.0] * 5) == []
