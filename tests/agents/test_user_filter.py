"""agents/user_filter.py: a misbehaving user filter is counted and dropped, never a crash."""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
import pytest
from numpy.typing import NDArray

from coopsense.agents.filter_api import SensorFilter
from coopsense.agents.user_filter import GuardedFilter
from coopsense.protocol.scenario import Scenario
from coopsense.protocol.user_arrays import Section

SC = Scenario.model_validate({"sensors": {"count": 4}})
C = SC.grid.n_cells
Floats = NDArray[np.float64]


class Scripted(SensorFilter):
    """Returns what the test puts in `made`, raises if it is an exception; records receives."""

    ARRAYS: ClassVar[Mapping[str, int]] = {"a": 1, "b": 2}

    def __init__(self, scenario: Scenario, sensor_id: int) -> None:
        super().__init__(scenario, sensor_id)
        self.made: Any = None
        self.got: list[tuple[int, NDArray[np.int64], dict[str, Floats]]] = []

    def sense(self, tick: int, cells: NDArray[np.int64], values: Floats, variances: Floats) -> None:
        if isinstance(self.made, Exception):
            raise self.made

    def frame(self, tick: int, round_: int) -> Any:
        if isinstance(self.made, Exception):
            raise self.made
        return self.made

    def receive(self, sender: int, cells: NDArray[np.int64], arrays: Mapping[str, Floats]) -> None:
        self.got.append((sender, cells, dict(arrays)))

    def estimate(self) -> Any:
        if isinstance(self.made, Exception):
            raise self.made
        return self.made


def guarded() -> tuple[GuardedFilter, Scripted, Counter[str]]:
    counts: Counter[str] = Counter()
    g = GuardedFilter(Scripted, SC, 1, counts, "mine")
    assert isinstance(g.filter, Scripted)
    return g, g.filter, counts


def test_a_good_frame_is_taken_as_a_frozen_copy() -> None:
    g, f, counts = guarded()
    a, b = np.array([1.0, 2.0]), np.ones((2, 2))
    f.made = (np.array([3, 7]), {"b": b, "a": a})
    section = g.frame(0, 1)
    assert section is not None
    assert list(section.arrays) == ["a", "b"]  # in the declared order
    a[0] = 99.0  # the filter changing its arrays later changes nothing sent
    assert section.arrays["a"].tolist() == [1.0, 2.0]
    assert not section.arrays["a"].flags.writeable
    assert section.cells.dtype == np.int64
    assert not counts


@pytest.mark.parametrize(
    "made",
    [
        (np.array([3, 3]), {"a": np.zeros(2), "b": np.zeros((2, 2))}),  # a repeated cell
        (np.array([C]), {"a": np.zeros(1), "b": np.zeros((1, 2))}),  # past the grid
        (np.array([1]), {"a": np.zeros(1)}),  # b missing
        (np.array([1]), {"a": np.zeros(2), "b": np.zeros((1, 2))}),  # a row too many
        (np.array([1]), {"a": np.zeros(1), "b": np.zeros((1, 3))}),  # b's columns
        (np.array([1]), {"a": np.array([np.nan]), "b": np.zeros((1, 2))}),  # not finite
        ("nonsense", {}),
    ],
)
def test_a_frame_not_as_declared_is_counted_and_not_sent(made: Any) -> None:
    g, f, counts = guarded()
    f.made = made
    assert g.frame(0, 1) is None
    assert counts == {"user-frame-invalid/mine": 1}


def test_a_filter_that_raises_is_counted_and_its_output_dropped() -> None:
    g, f, counts = guarded()
    f.made = RuntimeError("boom")
    g.sense(0, np.array([1]), np.array([1.0]), np.array([1.0]))
    assert g.frame(0, 1) is None
    est, conf = g.estimate()
    assert np.isnan(est).all()
    assert (conf == 0).all()
    assert counts == {"user-filter-error/mine": 3}


def test_a_filter_that_cannot_be_built_runs_as_one_that_knows_nothing() -> None:
    counts: Counter[str] = Counter()

    class Refuses(Scripted):
        def __init__(self, scenario: Scenario, sensor_id: int) -> None:
            raise ValueError("no")

    g = GuardedFilter(Refuses, SC, 0, counts, "mine")
    assert g.frame(0, 1) is None
    assert np.isnan(g.estimate()[0]).all()
    assert counts == {"user-filter-error/mine": 1}


def test_a_received_section_not_as_declared_is_rejected() -> None:
    g, f, counts = guarded()
    good = Section(np.array([2], np.int32), {"a": np.zeros(1), "b": np.zeros((1, 2))})
    g.receive(3, good)
    g.receive(3, Section(np.array([2], np.int32), {"a": np.zeros(1)}))
    g.receive(3, Section(np.array([2], np.int32), {"b": np.zeros((1, 2)), "a": np.zeros(1)}))
    assert [s for s, _, _ in f.got] == [3]
    assert f.got[0][1].dtype == np.int64
    assert counts == {"user-frame-rejected/mine": 2}


def test_a_map_of_the_wrong_shape_is_a_failure() -> None:
    g, f, counts = guarded()
    f.made = (np.zeros(C - 1), np.zeros(C - 1))
    assert np.isnan(g.estimate()[0]).all()
    f.made = (np.arange(C, dtype=float), np.ones(C))
    assert g.estimate()[0].tolist() == list(range(C))
    assert counts == {"user-filter-error/mine": 1}


class Beaconing(Scripted):
    """Scripted, with a beacon part of its own: what the test puts in `beacon_made`."""

    BEACON: ClassVar[Mapping[str, int]] = {"v": 1}

    def __init__(self, scenario: Scenario, sensor_id: int) -> None:
        super().__init__(scenario, sensor_id)
        self.beacon_made: Any = None
        self.beacons: list[tuple[int, NDArray[np.int64], dict[str, Floats]]] = []

    def beacon(self, tick: int) -> Any:
        return self.beacon_made

    def heard_beacon(
        self, sender: int, cells: NDArray[np.int64], arrays: Mapping[str, Floats]
    ) -> None:
        self.beacons.append((sender, cells, dict(arrays)))


def test_a_beacon_part_is_checked_against_beacon_as_a_frame_is_against_arrays() -> None:
    counts: Counter[str] = Counter()
    g = GuardedFilter(Beaconing, SC, 1, counts, "mine")
    f = g.filter
    assert isinstance(f, Beaconing)
    f.beacon_made = (np.array([2, 5]), {"v": np.array([0.5, 0.25])})
    part = g.beacon(0)
    assert part is not None
    assert part.arrays["v"].tolist() == [0.5, 0.25]
    f.beacon_made = (np.array([2, 5]), {"a": np.zeros(2)})  # a frame's array, not BEACON's
    assert g.beacon(0) is None
    g.heard_beacon(3, Section(np.array([4], np.int32), {"v": np.ones(1)}))
    g.heard_beacon(3, Section(np.array([4], np.int32), {"a": np.zeros(1), "b": np.zeros((1, 2))}))
    assert [(s, c.tolist()) for s, c, _ in f.beacons] == [(3, [4])]
    assert counts == {"user-frame-invalid/mine": 1, "user-frame-rejected/mine": 1}


def test_a_filter_without_beacon_arrays_puts_nothing_in_the_beacon() -> None:
    g, f, counts = guarded()
    f.made = (np.array([1]), {"a": np.zeros(1), "b": np.zeros((1, 2))})  # what frame() says
    assert g.beacon(0) is None
    assert not counts
