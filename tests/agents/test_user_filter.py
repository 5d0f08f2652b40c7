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
        (np.array([1]), np.array([0.5])),  # arrays, not a mapping of them
        (np.array([1]), {"a": [10**400], "b": np.zeros((1, 2))}),  # past float64
        # more than a section may weigh, to leave room in the message for the other filters
        (np.arange(2), {"a": np.zeros(2), "b": np.zeros((2, 2**17))}),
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


class Listing(Scripted):
    """A frame with free-form lists besides its per-cell arrays; records every hook."""

    LISTS: ClassVar[Mapping[str, tuple[str, int]]] = {"to": ("int64", 1), "w": ("float64", 2)}

    def __init__(self, scenario: Scenario, sensor_id: int) -> None:
        super().__init__(scenario, sensor_id)
        self.calls: list[tuple[Any, ...]] = []
        self.saved: Any = {"mass": np.ones((2, 2))}

    def start(self, tick: int) -> None:
        self.calls.append(("start", tick))

    def skip(self, tick: int, cells: NDArray[np.int64], values: Floats, variances: Floats) -> None:
        self.calls.append(("skip", tick, cells.tolist()))

    def links(self, tick: int, receivers: NDArray[np.int64]) -> None:
        self.calls.append(("links", tick, receivers.tolist()))

    def forget(self, sender: int) -> None:
        self.calls.append(("forget", sender))

    def receive_late(
        self,
        sender: int,
        tick: int,
        round_: int,
        cells: NDArray[np.int64],
        arrays: Mapping[str, NDArray[Any]],
    ) -> None:
        self.calls.append(("late", sender, tick, round_, arrays["to"].tolist()))

    def state(self) -> Any:
        return self.saved

    def restore(self, state: Mapping[str, Floats]) -> None:
        self.calls.append(("restore", {k: v.tolist() for k, v in state.items()}))


def listing() -> tuple[GuardedFilter, Listing, Counter[str]]:
    counts: Counter[str] = Counter()
    g = GuardedFilter(Listing, SC, 1, counts, "mine")
    assert isinstance(g.filter, Listing)
    return g, g.filter, counts


PER_CELL = {"a": np.zeros(1), "b": np.zeros((1, 2))}


def test_lists_of_any_rows_travel_after_the_per_cell_arrays_with_their_dtypes() -> None:
    g, f, counts = listing()
    f.made = (np.array([3]), PER_CELL | {"to": [4, 6, 9], "w": np.zeros((0, 2))})
    section = g.frame(0, 1)
    assert section is not None
    assert list(section.arrays) == ["a", "b", "to", "w"]
    assert section.arrays["to"].dtype == np.int64
    assert section.arrays["to"].tolist() == [4, 6, 9]
    assert section.arrays["w"].shape == (0, 2)
    assert not counts


@pytest.mark.parametrize(
    "lists",
    [
        {"to": [0.5], "w": np.zeros((1, 2))},  # not integers
        {"to": [1], "w": np.zeros((1, 3))},  # columns not as declared
        {"to": [1], "w": np.array([[np.nan, 0.0]])},  # a float list is finite
        {"to": [[1]], "w": np.zeros((1, 2))},  # a width-1 list is 1-D
        {"to": [1]},  # a list missing
        {"to": [2**70], "w": np.zeros((1, 2))},  # past int64
        {"to": np.array([2**63], np.uint64), "w": np.zeros((1, 2))},  # past int64, unsigned
        {"to": np.array([True]), "w": np.zeros((1, 2))},  # not integers either
    ],
)
def test_a_list_not_as_declared_is_counted_and_the_frame_not_sent(lists: dict[str, Any]) -> None:
    g, f, counts = listing()
    f.made = (np.array([3]), PER_CELL | lists)
    assert g.frame(0, 1) is None
    assert counts == {"user-frame-invalid/mine": 1}


def test_a_received_list_of_another_dtype_or_width_is_rejected() -> None:
    g, f, counts = listing()
    good = {"to": np.array([1], np.int64), "w": np.zeros((2, 2))}
    g.receive(2, Section(np.array([3], np.int32), PER_CELL | good))
    g.receive(2, Section(np.array([3], np.int32), PER_CELL | good | {"to": np.array([1.0])}))
    g.receive(2, Section(np.array([3], np.int32), PER_CELL | good | {"w": np.zeros((2, 1))}))
    assert [s for s, _, _ in f.got] == [2]
    assert counts == {"user-frame-rejected/mine": 2}


def test_every_hook_reaches_the_filter_and_links_only_when_it_asks() -> None:
    g, f, _ = listing()
    g.start(4)
    g.skip(5, np.array([7]), np.ones(1), np.ones(1))
    g.links(5, np.array([0, 2]))  # Listing has no LINKS: not told
    g.forget(3)
    late = {"to": np.array([8], np.int64), "w": np.zeros((0, 2))}
    g.receive_late(2, 4, 3, Section(np.array([3], np.int32), PER_CELL | late))
    g.restore({"mass": np.zeros(2)})
    assert f.calls == [
        ("start", 4),
        ("skip", 5, [7]),
        ("forget", 3),
        ("late", 2, 4, 3, [8]),
        ("restore", {"mass": [0.0, 0.0]}),
    ]
    g.wants_links = True
    g.links(6, np.array([0, 2]))
    assert f.calls[-1] == ("links", 6, [0, 2])


def test_a_state_that_is_not_float_arrays_by_plain_names_is_counted_and_kept_out() -> None:
    g, f, counts = listing()
    assert g.state()["mass"].tolist() == [[1.0, 1.0], [1.0, 1.0]]
    for bad in ({"no/slash": np.zeros(1)}, {"m": "text"}, 7):
        f.saved = bad
        assert g.state() == {}
    assert counts == {"user-filter-error/mine": 3}


def test_what_a_receiver_is_given_is_read_only_so_no_other_receiver_sees_a_change() -> None:
    class Scribbles(Scripted):
        def receive(
            self, sender: int, cells: NDArray[np.int64], arrays: Mapping[str, Floats]
        ) -> None:
            super().receive(sender, cells, arrays)
            arrays["a"] = np.ones(1)  # type: ignore[index]  # a mapping is not for writing

    counts: Counter[str] = Counter()
    one = GuardedFilter(Scribbles, SC, 1, counts, "mine")
    other = GuardedFilter(Scripted, SC, 2, counts, "mine")
    shared = Section(np.array([2], np.int32), {"a": np.zeros(1), "b": np.zeros((1, 2))})
    one.receive(3, shared)  # the reference hands every receiver the same section
    other.receive(3, shared)
    assert isinstance(other.filter, Scripted)
    assert other.filter.got[0][2]["a"].tolist() == [0.0]
    assert counts == {"user-filter-error/mine": 1}


def test_a_hook_is_the_classs_method_even_when_the_instance_has_an_attribute_of_its_name() -> None:
    class Keeps(Listing):
        def __init__(self, scenario: Scenario, sensor_id: int) -> None:
            super().__init__(scenario, sensor_id)
            self.start = 3  # type: ignore[assignment,method-assign]  # an old filter's own field

    counts: Counter[str] = Counter()
    g = GuardedFilter(Keeps, SC, 1, counts, "mine")
    g.start(5)
    assert isinstance(g.filter, Keeps)
    assert g.filter.calls == [("start", 5)]
    assert not counts


@pytest.mark.parametrize(
    "saved",
    [
        {"mass": 10**400},  # past float64
        {"mass": np.zeros(2, dtype=[("x", "f8"), ("y", "i4")])},  # not numbers at all
    ],
)
def test_a_state_or_a_checkpoint_that_is_not_float64_is_counted_never_raised(saved: Any) -> None:
    g, f, counts = listing()
    f.saved = saved
    assert g.state() == {}
    g.restore(saved)
    assert [c for c in f.calls if c[0] == "restore"] == []
    assert counts == {"user-filter-error/mine": 2}
