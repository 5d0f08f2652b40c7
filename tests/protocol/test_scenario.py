import json
from pathlib import Path

import pytest

from coopsense.protocol.scenario import Scenario, ScenarioError, load_scenario, parse_scenario


def test_defaults_are_the_paper_scenario() -> None:
    sc = Scenario()
    assert [c.weight for c in sc.field.components] == [30, 10, 8, 20]
    assert sc.field.components[0].cov == ((2.25, 0.2999), (0.2999, 2.25))
    assert sc.grid.n_cells == 625
    assert sc.sensors.count == 20
    assert sc.sensors.comm_range == 1.2
    assert sc.lattice_distance == pytest.approx(1.0)
    assert sc.consensus.iterations == 5
    assert 0 < sc.c2w < sc.c2w_bound == pytest.approx(0.01 / 4)
    assert 0 < sc.c1w < sc.c1w_bound == pytest.approx(2 * 0.01 / (4 * 19))


def test_c2w_outside_bound_24_names_the_field_and_the_rule() -> None:
    with pytest.raises(ScenarioError, match=r"consensus\.c2w = 0\.01 is outside bound \(24\)"):
        parse_scenario({"consensus": {"c2w": 0.01}})


def test_c1w_outside_bound_19_is_refused() -> None:
    with pytest.raises(ScenarioError, match=r"bound \(19\)"):
        parse_scenario({"consensus": {"c1w": 0.001}})


@pytest.mark.parametrize(
    ("data", "where"),
    [
        ({"sensors": {"count": 0}}, "sensors.count"),
        ({"grid": {"x_min": 5, "x_max": 1}}, "grid"),
        ({"dt": -1}, "dt"),
        ({"flocking": {"a": 6, "b": 5}}, "a <= b"),
        (
            {"field": {"components": [{"weight": 1, "mean": [0, 0], "cov": [[1, 2], [2, 1]]}]}},
            "positive definite",
        ),
        ({"radio": {"loss": {"model": "bernoulli", "p": 1.5}}}, "radio.loss.p"),
        ({"sensors": {"nmae": 3}}, "nmae"),
    ],
)
def test_bad_values_get_a_message_naming_them(data: dict[str, object], where: str) -> None:
    with pytest.raises(ScenarioError) as err:
        parse_scenario(data)
    assert where in str(err.value)


def test_loads_toml_and_json(tmp_path: Path) -> None:
    toml = tmp_path / "s.toml"
    toml.write_text(
        "seed = 4\n[sensors]\ncount = 7\n[[field.components]]\nweight = 2.0\n"
        "mean = [0.0, 0.0]\ncov = [[1.0, 0.0], [0.0, 1.0]]\n"
    )
    sc = load_scenario(toml)
    assert sc.seed == 4
    assert sc.sensors.count == 7
    assert len(sc.field.components) == 1
    js = tmp_path / "s.json"
    js.write_text(json.dumps(sc.model_dump(mode="json")))
    assert load_scenario(js) == sc


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("s.toml", "seed = [", "does not parse"),
        ("s.json", "{", "does not parse"),
        ("s.yaml", "seed: 1", "must end in .toml or .json"),
    ],
)
def test_unusable_files_are_refused_clearly(
    tmp_path: Path, name: str, text: str, message: str
) -> None:
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(ScenarioError, match=message):
        load_scenario(path)


def test_a_missing_file_is_refused_clearly(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "nope.toml")


def test_a_path_given_as_a_string_is_read_as_the_same_file(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text("seed = 9\n[sensors]\ncount = 5\n")
    assert load_scenario(str(path)) == load_scenario(path)
    assert load_scenario(str(path)).sensors.count == 5


@pytest.mark.parametrize("given", [b"s.toml", 7, None])
def test_a_file_named_by_neither_a_path_nor_a_string_is_one_line(given: object) -> None:
    with pytest.raises(ScenarioError) as err:
        load_scenario(given)  # type: ignore[arg-type]
    assert str(err.value) == f"a scenario file is named by a path or a string, not {given!r}"


def test_a_file_that_is_not_text_is_refused_in_one_line(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_bytes(b"seed = \xff\xfe\n")
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert str(err.value).startswith(f"scenario file {path} is not UTF-8 text")
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("specs", "why"),
    [
        (["a.py:stream"], "built-in map"),
        (["centralized"], "built-in map"),
        (["a.py:Mine", "b.py:Mine"], "two user filters have one name"),
        (["a.py:no-dash"], "name a class"),
    ],
)
def test_user_filters_need_names_of_their_own(specs: list[str], why: str) -> None:
    with pytest.raises(ScenarioError, match=why):
        parse_scenario({"consensus": {"user_filters": specs}})


def test_a_user_filters_map_is_named_by_its_class_or_entry_point() -> None:
    sc = parse_scenario({"consensus": {"user_filters": ["/x/c:/f.py:Mine", "gossip"]}})
    assert sc.consensus.user_maps == ("Mine", "gossip")
