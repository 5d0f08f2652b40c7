"""agents/filter_loader.py: a user filter from a file or an entry point, or a one-line why."""

from __future__ import annotations

from importlib.metadata import EntryPoint, EntryPoints
from pathlib import Path

import pytest

from coopsense.agents import filter_loader
from coopsense.agents.filter_loader import FilterSpecError, check_filters, load_filter
from coopsense.protocol.scenario import Scenario

GOOD = """
import numpy as np
from coopsense import SensorFilter

class Still(SensorFilter):
    ARRAYS = {"x": 1}
    def sense(self, tick, cells, values, variances): pass
    def frame(self, tick, round_): return np.zeros(0, np.int64), {"x": np.zeros(0)}
    def receive(self, sender, cells, arrays): pass
    def estimate(self): return np.full(self.n_cells, np.nan), np.zeros(self.n_cells)

class Raises(Still):
    def __init__(self, scenario, sensor_id):
        raise RuntimeError("no\\nluck")

class BadArrays(Still):
    ARRAYS = {"no-dash": 1}

class BadBeacon(Still):
    BEACON = {"v": 0}

class BadLists(Still):
    LISTS = {"to": ("int32", 1)}

class ListsAsArrays(Still):
    LISTS = {"x": ("int64", 1)}

class WideLists(Still):
    LISTS = {"to": ("int64", 2**31)}

class BadHears(Still):
    HEARS = "everyone"

class BadLinks(Still):
    LINKS = 1

class Streaming(Still):
    LISTS = {"to": ("int64", 1), "rho": ("float64", 2)}
    HEARS = "in_range"
    LINKS = True

class NotOne:
    pass
"""


@pytest.fixture
def module(tmp_path: Path) -> Path:
    path = tmp_path / "mine.py"
    path.write_text(GOOD)
    return path


def test_a_file_and_a_class_give_the_class(module: Path) -> None:
    cls = load_filter(f"{module}:Still")
    assert cls.__name__ == "Still"
    assert cls.ARRAYS == {"x": 1}
    check_filters(Scenario.model_validate({"consensus": {"user_filters": [f"{module}:Still"]}}))
    assert load_filter(f"{module}:Streaming").LINKS is True


@pytest.mark.parametrize(
    ("spec", "why"),
    [
        ("{m}:Missing", "the file has no class Missing"),
        ("{m}:NotOne", "NotOne is not a filter"),
        ("{m}:np", "np is not a filter"),
        ("{m}:BadArrays", "its ARRAYS must map names"),
        ("{m}:BadBeacon", "its BEACON must map names"),
        ("{m}:BadLists", "its LISTS must map names"),
        ("{m}:WideLists", "its LISTS must map names"),
        ("{m}:ListsAsArrays", "a name is in both its ARRAYS and its LISTS"),
        ("{m}:BadHears", "its HEARS must be"),
        ("{m}:BadLinks", "its LINKS must be True or False"),
        ("/no/such/file.py:X", "no such file /no/such/file.py"),
        ("not_installed", "neither path.py:ClassName nor an installed filter"),
    ],
)
def test_a_bad_spec_says_why_in_one_line(module: Path, spec: str, why: str) -> None:
    with pytest.raises(FilterSpecError, match=why) as err:
        load_filter(spec.format(m=module))
    assert "\n" not in str(err.value)


def test_a_file_that_raises_on_import_is_a_bad_spec(tmp_path: Path) -> None:
    path = tmp_path / "broken.py"
    path.write_text("raise ImportError('gone')\n")
    with pytest.raises(FilterSpecError, match="importing the file raised ImportError: gone"):
        load_filter(f"{path}:X")


def test_a_filter_that_raises_when_built_is_refused_naming_its_spec(module: Path) -> None:
    spec = f"{module}:Raises"
    sc = Scenario.model_validate({"consensus": {"user_filters": [spec]}})
    with pytest.raises(FilterSpecError) as err:
        check_filters(sc)
    assert err.value.spec == spec
    assert err.value.why == "building it raised RuntimeError: no luck"


def test_an_installed_entry_point_of_the_group_is_found_by_its_name(
    module: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import sys  # the entry point's module must be importable by name

    monkeypatch.syspath_prepend(str(module.parent))
    monkeypatch.delitem(sys.modules, "mine", raising=False)
    points = EntryPoints([EntryPoint("still", "mine:Still", filter_loader.ENTRY_POINT_GROUP)])

    def entry_points(group: str) -> EntryPoints:
        assert group == "coopsense.filters"
        return points

    monkeypatch.setattr(filter_loader, "entry_points", entry_points)
    assert load_filter("still").__name__ == "Still"
