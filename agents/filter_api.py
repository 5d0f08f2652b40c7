"""The filter interface: one sensor's share of a distributed estimator, sans-IO.

Subclass `SensorFilter` and name it with `--filter path/to/file.py:ClassName` (or in the
scenario, `consensus.user_filters`, or as an entry point of the group `coopsense.filters`):
every sensor then runs one instance of it beside the built-in filters, in the emulator
(`agents.node.SensorNode`) and in the reference simulation alike, and its map is reported
beside the centralized one under the class's name. DESIGN.md §3.10 has the whole contract.

A tick calls, in this order (the same in the reference and in a node, so a deterministic
filter gives the same maps in both, to the last bit in lockstep):

    start(tick)                              once, the first tick this incarnation hears of
    sense(tick, cells, values, variances)    the sensor's readings (eqs 3-5)
    beacon(tick) -> (cells, arrays)          what its beacon carries (only if BEACON)
    heard_beacon(sender, cells, arrays)      each neighbour's beacon part, in id order
    begin_tick(tick, neighbours)             N_i(t): the sensors whose beacon it heard
    links(tick, receivers)                   D_i(t): whom to send to (only if LINKS)
    for each round l = 1..L:
        frame(tick, l) -> (cells, arrays)    what it sends: `arrays` as ARRAYS, then LISTS
        receive(sender, cells, arrays)       each frame heard (HEARS says whose), in id order
        end_round(tick, l)
    end_tick(tick)

`estimate()` may be asked at any time. Besides, as they happen: `forget(sender)` when a
sender is gone (its token went, or its new incarnation is heard: what the filter kept of it
is stale), and in real time `skip(tick, ...)` for a tick the sensor fell too far behind to run
and `receive_late(sender, tick, round_, ...)` for a frame of another round than the one under
way. `state()` is what a checkpoint keeps, given back by `restore` to a sensor started again.
The harness calls these names on the filter's class (an instance attribute of the same name
does not hide the method), so a filter's own fields take other names.

A method that raises, or a frame that is not as declared, is counted
(`user-filter-error/<name>`, `user-frame-invalid/<name>`, `user-frame-rejected/<name>`, in the
sensor's counts) and that output dropped: the sensor and the other filters go on.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Any, ClassVar, Literal

import numpy as np
from numpy.typing import NDArray

from coopsense.protocol.scenario import Scenario

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
Frame = tuple[NDArray[np.integer[Any]], Mapping[str, NDArray[Any]]]
Arrays = Mapping[str, NDArray[Any]]  # as received: ARRAYS float64, then LISTS as declared


class SensorFilter(ABC):
    """One sensor's state of a filter, built from the scenario and the sensor's id.

    `ARRAYS` declares the named float64 arrays a frame carries, name -> columns, each with one
    row per cell sent (columns 1: a 1-D array of one value per cell); a received frame is
    checked against it. `BEACON` declares, the same way, what the filter puts in the sensor's
    beacon (round 0), for what its neighbours need before the first round (the cells it
    observes and how well, say); empty: no beacon part. `LISTS` declares free-form arrays a
    frame carries after its ARRAYS, name -> (dtype, columns), dtype "int64" or "float64", any
    rows (whom a frame is for, sequence numbers, a protocol's own records). Names are ASCII
    letters, digits and _.

    `HEARS` says whose frames `receive` is given: "neighbours", those of N_i(t) (the sensors
    whose beacon this tick was heard); "in_range", every frame the radio delivered this round,
    from any sensor in range (a beacon may be lost while frames still come). With `LINKS`, the
    filter is told D_i(t) each tick (`links`), whom its frames are for under the link rule the
    streaming filter uses (DESIGN.md §3.4): the sensors heard lately, held over lost beacons
    while dead-reckoning keeps them in range, and dropped once their liveliness token goes.

    A DETERMINISTIC filter's lockstep maps are compared with the reference's (`coopsense run`
    reports how far apart).
    """

    ARRAYS: ClassVar[Mapping[str, int]] = {}
    LISTS: ClassVar[Mapping[str, tuple[str, int]]] = {}
    BEACON: ClassVar[Mapping[str, int]] = {}
    HEARS: ClassVar[Literal["neighbours", "in_range"]] = "neighbours"
    LINKS: ClassVar[bool] = False
    DETERMINISTIC: ClassVar[bool] = True  # a pure function of what it is fed (no clock, no RNG)

    def __init__(self, scenario: Scenario, sensor_id: int) -> None:
        self.scenario = scenario
        self.sensor_id = sensor_id
        self.n_cells = scenario.grid.n_cells

    def start(self, tick: int) -> None:  # noqa: B027 - optional hooks
        """The first tick this incarnation of the sensor hears of, before anything else of it
        (0 in a mission from the start; later for a sensor started while one is under way)."""

    @abstractmethod
    def sense(self, tick: int, cells: IntArray, values: FloatArray, variances: FloatArray) -> None:
        """This tick's readings: the cells observed (sorted), the values m and their
        variances V (eq 5); empty in a quiet tick."""

    def beacon(self, tick: int) -> Frame:  # noqa: ARG002 - a default, for filters without one
        """What this sensor's beacon carries for the filter, after `sense`: the cells it speaks
        of (strictly increasing) and one array per name of BEACON. Asked only if BEACON is
        not empty."""
        return np.zeros(0, dtype=np.int64), {}

    def heard_beacon(  # noqa: B027 - optional hooks
        self, sender: int, cells: IntArray, arrays: Mapping[str, FloatArray]
    ) -> None:
        """A neighbour's beacon part (as checked), before `begin_tick`, senders in id order."""

    def begin_tick(self, tick: int, neighbours: IntArray) -> None:  # noqa: B027 - optional hooks
        """The tick's neighbours N_i(t) (sorted ids), heard in its beacon round."""

    def links(self, tick: int, receivers: IntArray) -> None:  # noqa: B027 - optional hooks
        """D_i(t), whom this tick's frames are for (sorted ids); called only if LINKS."""

    @abstractmethod
    def frame(self, tick: int, round_: int) -> Frame:
        """What this sensor sends in round `round_`: the cells it speaks of (strictly
        increasing, below the grid's cells) and one array per name of ARRAYS, one row a cell."""

    @abstractmethod
    def receive(self, sender: int, cells: IntArray, arrays: Arrays) -> None:
        """A frame of this round, as checked (read-only arrays): from a neighbour, or with
        HEARS "in_range" from any sensor heard."""

    def end_round(self, tick: int, round_: int) -> None:  # noqa: B027 - optional hooks
        """Every frame of round `round_` that came is received."""

    def end_tick(self, tick: int) -> None:  # noqa: B027 - optional hooks
        """The tick's last round is over."""

    def skip(  # noqa: B027 - optional hooks
        self, tick: int, cells: IntArray, values: FloatArray, variances: FloatArray
    ) -> None:
        """Real time: a tick this sensor fell too far behind to run, with its readings; no
        beacon or round of it follows."""

    def receive_late(  # noqa: B027 - optional hooks
        self, sender: int, tick: int, round_: int, cells: IntArray, arrays: Arrays
    ) -> None:
        """Real time: a frame of round `round_` of `tick`, another round than the one under
        way (late, mostly; or from a sensor ahead), as checked; each sender's in the order it
        sent them."""

    def forget(self, sender: int) -> None:  # noqa: B027 - optional hooks
        """`sender` is gone: its token went (it crashed, froze, paused), or its new
        incarnation was heard; what it knew is gone."""

    def state(self) -> Mapping[str, FloatArray]:
        """What a checkpoint keeps of the filter: float64 arrays, by names of letters, digits
        and _."""
        return {}

    def restore(self, state: Mapping[str, FloatArray]) -> None:  # noqa: B027 - optional hooks
        """A checkpoint's `state()`, given back to a sensor started again before it runs a
        tick (`start`, and frames, may come before it when they reach the sensor first)."""

    @abstractmethod
    def estimate(self) -> tuple[FloatArray, FloatArray]:
        """(map, confidence) over the grid's cells, (C,) each; NaN where nothing is known."""
