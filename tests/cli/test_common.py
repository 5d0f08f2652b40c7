import json
from pathlib import Path

import pytest
import typer

from cli.common import parse_ids, scenario_from
from protocol.scenario import Scenario


def test_seed_and_overrides_apply_on_top_of_the_file(tmp_path: Path) -> None:
    path = tmp_path / "s.json"
    path.write_text(json.dumps({"seed": 3, "sensors": {"count": 6}}))
    assert scenario_from(path).seed == 3
    sc = scenario_from(path, 7, **{"sensors.count": 9, "radio.loss.p": None})
    assert sc.seed == 7
    assert sc.sensors.count == 9
    assert scenario_from(None, 7) == Scenario(seed=7)


def test_a_bad_override_exits_2_naming_the_field(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(typer.Exit) as err:
        scenario_from(None, 2**63)
    assert err.value.exit_code == 2
    assert "seed" in capsys.readouterr().err


def test_id_ranges() -> None:
    assert parse_ids("0-3,7", 10) == [0, 1, 2, 3, 7]
    for bad in ("3-1", "x", "0-10", "1,1"):
        with pytest.raises(typer.Exit):
            parse_ids(bad, 10)
