"""A user filter as the sensor runs it: every call guarded, every frame checked.

`GuardedFilter` wraps one sensor's instance of a `SensorFilter` for the node and the reference
alike, so both treat a misbehaving filter the same way: a method that raises is counted
(`user-filter-error/<name>`) and its output dropped (no frame that round; a NaN map); a frame of its
own that is not as its ARRAYS declare is counted `user-frame-invalid` and not sent, and one
received that is not is counted `user-frame-rejected` and not given to it. The sensor and
the other filters go on.
"""

from __future__ import annotations

import inspect
import re
from collections import Counter
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.filter_api import FloatArray, IntArray, SensorFilter
from coopsense.protocol.scenario import Scenario
from coopsense.protocol.user_arrays import Declared, DeclaredLists, Section, declared
from coopsense.protocol.wire import DEFAULT_LIMITS

NAME = re.compile(r"[A-Za-z0-9_]+")  # of an array, a list, a state's part
# a filter's section of one frame, at most: several fit in a message with the built-ins' blocks
MAX_SECTION_BYTES = DEFAULT_LIMITS.max_bytes // 8
_INT64_MAX = np.iinfo(np.int64).max
FAILURES = ("user-filter-error", "user-frame-invalid", "user-frame-rejected")


def _frozen(values: NDArray[Any], dtype: type) -> NDArray[Any]:
    out: NDArray[Any] = np.array(
        values, dtype=dtype
    )  # a copy: the filter may change its own arrays later
    out.flags.writeable = False
    return out


class GuardedFilter:
    """Sensor `sensor_id`'s instance of `cls`, counting its failures in `counts` as
    `<kind>/<name>` (`name`: its map's name; the kinds are FAILURES)."""

    def __init__(
        self,
        cls: type[SensorFilter],
        scenario: Scenario,
        sensor_id: int,
        counts: Counter[str],
        name: str,
    ) -> None:
        self.counts, self.name = counts, name
        self.n_cells = scenario.grid.n_cells
        self.arrays = tuple(cls.ARRAYS.items())
        self.lists = tuple(cls.LISTS.items())
        self.beacon_arrays = tuple(cls.BEACON.items())
        self.hears_in_range = cls.HEARS == "in_range"
        self.wants_links = cls.LINKS
        self.filter: SensorFilter | None = None
        self._bound: dict[str, Callable[..., Any] | None] = {}
        try:
            self.filter = cls(scenario, sensor_id)
        except Exception:  # noqa: BLE001 - the user's code must not crash the sensor
            self._count("user-filter-error")

    def _count(self, kind: str) -> None:
        self.counts[f"{kind}/{self.name}"] += 1

    def _call(self, method: Callable[..., Any] | None, *args: Any) -> Any:
        if method is None:
            return None
        try:
            return method(*args)
        except Exception:  # noqa: BLE001 - the user's code must not crash the sensor
            self._count("user-filter-error")
            return None

    def _method(self, name: str) -> Callable[..., Any] | None:
        """The filter's method `name`, as its class defines it: an attribute of the instance
        of the same name (a filter's own `state` array, say) does not hide it."""
        if name not in self._bound:
            found = None
            if self.filter is not None:
                raw = inspect.getattr_static(type(self.filter), name, None)
                bound = raw.__get__(self.filter, type(self.filter)) if raw is not None else None
                found = bound if callable(bound) else None
            self._bound[name] = found
        return self._bound[name]

    def sense(
        self, tick: int, cells: NDArray[np.integer[Any]], values: FloatArray, variances: FloatArray
    ) -> None:
        self._readings("sense", tick, cells, values, variances)

    def skip(
        self, tick: int, cells: NDArray[np.integer[Any]], values: FloatArray, variances: FloatArray
    ) -> None:
        self._readings("skip", tick, cells, values, variances)

    def _readings(
        self,
        method: str,
        tick: int,
        cells: NDArray[np.integer[Any]],
        values: FloatArray,
        variances: FloatArray,
    ) -> None:
        args = (_frozen(cells, np.int64), _frozen(values, np.float64))
        self._call(self._method(method), tick, *args, _frozen(variances, np.float64))

    def start(self, tick: int) -> None:
        self._call(self._method("start"), tick)

    def begin_tick(self, tick: int, neighbours: IntArray) -> None:
        self._call(self._method("begin_tick"), tick, _frozen(neighbours, np.int64))

    def links(self, tick: int, receivers: IntArray) -> None:
        if self.wants_links:
            self._call(self._method("links"), tick, _frozen(receivers, np.int64))

    def forget(self, sender: int) -> None:
        self._call(self._method("forget"), sender)

    def end_round(self, tick: int, round_: int) -> None:
        self._call(self._method("end_round"), tick, round_)

    def end_tick(self, tick: int) -> None:
        self._call(self._method("end_tick"), tick)

    def frame(self, tick: int, round_: int) -> Section | None:
        """This round's frame, checked as a receiver would (None: nothing to send)."""
        made = self._call(self._method("frame"), tick, round_)
        return self._section(made, self.arrays, self.lists)

    def beacon(self, tick: int) -> Section | None:
        """This tick's beacon part, checked as a receiver would (None: nothing to send, or a
        filter with no BEACON arrays)."""
        if not self.beacon_arrays:
            return None
        return self._section(self._call(self._method("beacon"), tick), self.beacon_arrays)

    def _section(self, made: Any, arrays: Declared, lists: DeclaredLists = ()) -> Section | None:
        """`made`, a filter's (cells, arrays), as a Section if it is as `arrays` and `lists`
        declare (a list declared int64 must hold integers)."""
        if made is None:
            return None
        try:
            cells, given = made
            out = {name: _frozen(given[name], np.float64) for name, _ in arrays}
            for name, (dtype, _) in lists:
                value = np.asarray(given[name])
                if dtype == "int64" and value.size and not _int64s(value):
                    raise TypeError(f"{name} must hold int64 integers")
                out[name] = _frozen(value, np.dtype(dtype).type)
            section = Section(_frozen(cells, np.int64), out)
        except Exception:  # noqa: BLE001 - whatever the user's code made, it must not crash us
            self._count("user-frame-invalid")
            return None
        c = section.cells
        size = c.nbytes + sum(a.nbytes for a in out.values())
        ok = c.ndim == 1 and size <= MAX_SECTION_BYTES and declared(section, arrays, lists)
        ok = ok and (not len(c) or (c[0] >= 0 and c[-1] < self.n_cells))
        ok = ok and bool((np.diff(c) > 0).all())
        ok = ok and all(
            bool(np.isfinite(a).all()) for a in section.arrays.values() if a.dtype == np.float64
        )
        if not ok:
            self._count("user-frame-invalid")
            return None
        return section

    def receive(self, sender: int, section: Section) -> None:
        """A section of this round's frame, given to the filter if it is as declared."""
        self._give("receive", (sender,), section, self.arrays, self.lists)

    def receive_late(self, sender: int, tick: int, round_: int, section: Section) -> None:
        """A section of a frame of a round gone by (real time), given if it is as declared."""
        self._give("receive_late", (sender, tick, round_), section, self.arrays, self.lists)

    def heard_beacon(self, sender: int, section: Section) -> None:
        """A neighbour's beacon part, given to the filter if it is as declared."""
        self._give("heard_beacon", (sender,), section, self.beacon_arrays)

    def _give(
        self,
        method: str,
        head: tuple[int, ...],
        section: Section,
        arrays: Declared,
        lists: DeclaredLists = (),
    ) -> None:
        if not declared(section, arrays, lists):
            self._count("user-frame-rejected")
            return
        cells = _frozen(section.cells, np.int64)
        # read-only, so that what one receiver does to it no other sees (the reference hands
        # every receiver the same section)
        self._call(self._method(method), *head, cells, MappingProxyType(section.arrays))

    def state(self) -> dict[str, FloatArray]:
        """What a checkpoint keeps of the filter: its float64 arrays by name (none if its
        `state` raises or gives anything else, counted)."""
        got = self._call(self._method("state"))
        try:
            out = {k: np.array(v, dtype=np.float64) for k, v in dict(got or {}).items()}
            if not all(isinstance(k, str) and NAME.fullmatch(k) for k in out):
                raise TypeError("state names: letters, digits and _")
        except Exception:  # noqa: BLE001 - whatever the user's code gave, it must not crash us
            self._count("user-filter-error")
            return {}
        return out

    def restore(self, state: Mapping[str, NDArray[Any]]) -> None:
        """A checkpoint's state for the filter, as float64 (one that is not is counted)."""
        try:
            frozen = {k: _frozen(v, np.float64) for k, v in state.items()}
        except Exception:  # noqa: BLE001 - a damaged checkpoint must not crash the sensor
            self._count("user-filter-error")
            return
        self._call(self._method("restore"), frozen)

    def estimate(self) -> tuple[FloatArray, FloatArray]:
        """(map, confidence), (C,) each; NaN and 0 if the filter cannot say."""
        got = self._call(self._method("estimate"))
        try:
            est, conf = (np.array(a, dtype=np.float64) for a in got)
            if est.shape == conf.shape == (self.n_cells,) and not np.isinf(est).any():
                return est, np.nan_to_num(conf, nan=0.0, posinf=0.0, neginf=0.0)
        except Exception:  # noqa: BLE001, S110 - whatever it gave, it is no map: counted below
            pass
        if got is not None:
            self._count("user-filter-error")
        return np.full(self.n_cells, np.nan), np.zeros(self.n_cells)


def _int64s(value: NDArray[Any]) -> bool:
    """Whether an array of a filter's holds integers that int64 holds as they are."""
    if value.dtype.kind == "i":
        return True
    return value.dtype.kind == "u" and int(value.max()) <= _INT64_MAX
