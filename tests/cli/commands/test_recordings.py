"""`coopsense run --record`, `coopsense replay` and `coopsense inspect`, as a user runs them."""

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from PIL import Image, ImageSequence
from typer.testing import CliRunner

from coopsense.cli.app import app
from coopsense.protocol.bus import free_tcp_endpoint
from coopsense.protocol.checks import Context
from coopsense.protocol.frames import Batch, read
from tests.cli.mission.test_replay import recording

SMALL = {"seed": 4, "ticks": 30, "sensors": {"count": 6}, "consensus": {"maps": "all"}}
# what differs between a run and its replay: the wall clock of the command, and where it wrote
NOT_REPLAYED = ("command_seconds", "out")


@pytest.fixture(scope="module")
def mission(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A short lockstep mission with loss, run with --record: (its recording, its outputs)."""
    tmp = tmp_path_factory.mktemp("recorded")
    scenario = tmp / "small.json"
    scenario.write_text(json.dumps(SMALL))
    args = ["run", "--listen", free_tcp_endpoint(), "--scenario", str(scenario), "--quiet"]
    args += ["--out", str(tmp / "live"), "--swarm", "rec", "--loss", "0.2"]
    result = CliRunner().invoke(app, [*args, "--record", str(tmp / "m.mcap")])
    assert result.exit_code == 0, result.output
    return tmp / "m.mcap", tmp / "live"


@pytest.mark.slow
def test_a_replay_s_summary_equals_the_live_run_s(
    mission: tuple[Path, Path], tmp_path: Path
) -> None:
    path, live = mission
    result = CliRunner().invoke(app, ["replay", str(path), "--out", str(tmp_path), "--json"])
    assert result.exit_code == 0, result.output
    ran = json.loads((live / "metrics.json").read_text())
    replayed = json.loads((tmp_path / "metrics.json").read_text())
    assert json.loads(result.stdout) == replayed
    assert ran["radio"]["frames_delivered"] > 0
    assert ran["radio"]["frames_dropped"] > 0
    for key in NOT_REPLAYED:
        assert ran.pop(key) != replayed.pop(key)
    assert replayed == ran  # every figure, warning, count, the mission's own wall time
    with np.load(live / "maps.npz") as a, np.load(tmp_path / "maps.npz") as b:
        assert a.files == b.files
        for name in a.files:
            np.testing.assert_array_equal(a[name], b[name])
    assert sorted(p.name for p in tmp_path.glob("*.png")) == sorted(ran["figures"])
    # the animation, from the shown sensor's maps the recorder took at run's snapshot ticks
    with Image.open(live / "flock.gif") as a, Image.open(tmp_path / "flock.gif") as b:
        pictures = [sum(1 for _ in ImageSequence.Iterator(gif)) for gif in (a, b)]
    assert 1 < pictures[0] == pictures[1]


def _frames_in(path: Path) -> int:
    """Frames inside the recorded radio/tx batches (read as WIRE.md says, not by the recorder)."""
    count = 0
    with path.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            if channel.metadata.get("family") == "radio/tx/*":
                batch = read(message.data, (Batch,), Context(6, 625, 2))
                count += len(list(batch.messages()))
    return count


@pytest.mark.slow
def test_the_recording_holds_every_frame_sent_and_every_delivery(
    mission: tuple[Path, Path],
) -> None:
    path, live = mission
    ran = json.loads((live / "metrics.json").read_text())
    result = CliRunner().invoke(app, ["inspect", str(path), "--json"])
    assert result.exit_code == 0, result.output
    held = json.loads(result.stdout)
    assert (held["swarm"], held["sensors"], held["has_end"]) == ("rec", 6, True)
    assert held["ticks"] == ran["scenario"]["ticks"]
    assert held["alive_at_end"] == list(range(6))
    by_family: dict[str, int] = {}
    for c in held["channels"]:
        by_family[c["family"]] = by_family.get(c["family"], 0) + c["messages"]
    assert by_family["world/state"] == ran["scenario"]["ticks"] + 1  # the last one is final
    assert by_family["foxglove/sensors"] == by_family["world/state"]
    assert _frames_in(path) == ran["radio"]["frames_sent"]
    decisions = 0
    with path.open("rb") as f:
        for _, _channel, message in make_reader(f).iter_messages(
            topics=["coopsense/rec/radio/decisions"]
        ):
            decisions += sum(len(s) for s in json.loads(message.data)["senders"])
    assert decisions == ran["radio"]["frames_delivered"]
    assert "radio/rx/*" not in by_family  # the decisions, not the delivered bundles


def test_inspect_lists_a_recording(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    path.write_bytes(recording())
    result = CliRunner().invoke(app, ["inspect", str(path)])
    assert result.exit_code == 0, result.output
    for shown in ("world/tick/0-1", "coopsense-wire", "coopsense.WorldState", "rec"):
        assert shown in result.stdout


def test_replay_of_a_recording_without_its_end_exits_2(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    path.write_bytes(recording(with_end=False))
    result = CliRunner().invoke(app, ["replay", str(path), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2
    assert result.stderr.startswith(f"coopsense: {path}: the recording has no end")


@pytest.mark.parametrize("command", ["replay", "inspect"])
@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("missing.mcap", None, "no such file"),
        ("folder.mcap", "folder", "is a folder"),
        ("text.mcap", b"not a recording at all", "not an MCAP file"),
    ],
)
def test_a_bad_path_exits_2_with_one_line(
    tmp_path: Path, command: str, name: str, content: bytes | str | None, message: str
) -> None:
    path = tmp_path / name
    if content == "folder":
        path.mkdir()
    elif isinstance(content, bytes):
        path.write_bytes(content)
    result = CliRunner().invoke(app, [command, str(path)])
    assert result.exit_code == 2
    assert result.stderr.startswith(f"coopsense: {path}: {message}")
    assert result.stderr.count("\n") == 1


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["run", "--record", "out.txt"], "--record out.txt: a recording is an .mcap file"),
        (
            ["world", "--role", "radio", "--record", "x.mcap"],
            "--record x.mcap: only the process with the world role records",
        ),
    ],
)
def test_a_bad_record_option_exits_2(args: list[str], message: str) -> None:
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2
    assert message in result.stderr


def test_record_into_a_folder_exits_2(tmp_path: Path) -> None:
    folder = tmp_path / "f.mcap"
    folder.mkdir()
    result = CliRunner().invoke(app, ["run", "--record", str(folder)])
    assert result.exit_code == 2
    assert f"--record {folder}: is a folder" in result.stderr
