import json
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from coopsense.cli.app import app
from coopsense.cli.commands.common import output_folder, parse_ids, scenario_from
from coopsense.protocol.scenario import Scenario


def test_seed_and_overrides_apply_on_top_of_the_file(tmp_path: Path) -> None:
    path = tmp_path / "s.json"
    path.write_text(json.dumps({"seed": 3, "sensors": {"count": 6}}))
    assert scenario_from(path).seed == 3
    sc = scenario_from(path, 7, [("-n", "sensors.count", 9), ("--loss", "radio.loss.p", None)])
    assert sc.seed == 7
    assert sc.sensors.count == 9
    assert scenario_from(None, 7) == Scenario(seed=7)


def test_a_bad_override_exits_2_naming_the_field(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(typer.Exit) as err:
        scenario_from(None, 2**63)
    assert err.value.exit_code == 2
    assert capsys.readouterr().err.startswith(f"coopsense: --seed {2**63}: ")


def test_a_bad_option_is_named_as_typed_with_what_was_typed(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(typer.Exit):
        scenario_from(None, None, [("--maps", "consensus.maps", "stream,foo")])
    said = capsys.readouterr().err
    assert said.startswith("coopsense: --maps stream,foo: Input should be")
    assert said.count("\n") == 1


def test_id_ranges() -> None:
    assert parse_ids("0-3,7", 10) == [0, 1, 2, 3, 7]
    for bad in ("3-1", "x", "0-10", "1,1"):
        with pytest.raises(typer.Exit):
            parse_ids(bad, 10)


@pytest.mark.parametrize("part", [["world"], ["agents", "--ids", "0-3"]])
def test_a_bad_filter_exits_2_naming_it_before_the_part_starts(part: list[str]) -> None:
    result = CliRunner().invoke(app, [*part, "--filter", "nowhere.py:Mine"])
    assert result.exit_code == 2
    assert "coopsense: --filter 'nowhere.py:Mine': no such file nowhere.py" in result.stderr


def test_filter_is_added_to_the_scenarios_user_filters_with_its_path_made_absolute(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    example = Path(__file__).resolve().parents[3] / "examples" / "gossip_filter.py"
    (tmp_path / "mine.py").write_text(example.read_text() + "\n\nclass Again(Gossip):\n    pass\n")
    monkeypatch.chdir(tmp_path)
    scenario = tmp_path / "s.json"
    scenario.write_text(json.dumps({"consensus": {"user_filters": [f"{example}:Gossip"]}}))
    sc = scenario_from(scenario, filters=["mine.py:Again"])
    assert sc.consensus.user_filters == (f"{example}:Gossip", f"{tmp_path / 'mine.py'}:Again")
    assert sc.consensus.user_maps == ("Gossip", "Again")


@pytest.mark.parametrize(
    "command",
    [
        ["run"],
        ["reproduce"],
        ["world", "-e", "tcp/127.0.0.1:9"],
        ["replay", "missing.mcap"],
        ["access", "--batch", "0-9", "--batch", "10-19"],
    ],
)
def test_an_out_that_is_a_file_exits_2_naming_it_before_anything_runs(
    command: list[str], tmp_path: Path
) -> None:
    taken = tmp_path / "taken"
    taken.write_text("mine")
    result = CliRunner().invoke(app, [*command, "--out", str(taken)])
    assert result.exit_code == 2, result.output
    assert result.output.strip().splitlines() == [f"coopsense: --out {taken}: not a folder"]
    assert taken.read_text() == "mine"  # lost nothing


def test_an_out_folder_is_made_with_its_parents(tmp_path: Path) -> None:
    deep = tmp_path / "a" / "b"
    assert output_folder(deep) == deep
    assert deep.is_dir()
