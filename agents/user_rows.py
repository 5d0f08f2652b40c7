"""The user filters of a batch of sensors: one guarded instance per row and filter, called in
the fixed order of `agents.filter_api`, fed from frame tables.

A user filter is the user's Python, one sensor's state at a time, so it is not vectorised:
each row holds its own `GuardedFilter` of every filter of `scenario.consensus.user_filters`
(slot k: the k-th). What a batch does at once is carry their sections: each row's part of a
beacon or a round frame is packed into the generic section (`protocol.user_arrays`) and laid
out as columns beside the built-in filters' blocks; a frame heard by several rows is unpacked
once. The reference and a sensor host run this same code, so a deterministic filter gives the
same maps in both, to the last bit.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.filter_api import FloatArray, IntArray
from coopsense.agents.filter_loader import load_filters
from coopsense.agents.user_filter import GuardedFilter
from coopsense.protocol.frame_table import Column, FrameTable
from coopsense.protocol.frames import RoundFrame
from coopsense.protocol.scenario import Scenario
from coopsense.protocol.user_arrays import BLOCKS, Section, pack, unpack

Give = Callable[[GuardedFilter, int, int, Section], None]  # (filter, frame, sender, section)


class UserRows:
    """Every row's instances of the user filters; `counts[row]` counts each row's failures."""

    def __init__(self, scenario: Scenario, ids: IntArray, counts: Sequence[Counter[str]]) -> None:
        self.scenario = scenario
        self.ids = ids
        self.counts = counts
        self.classes = load_filters(scenario)
        self.names = scenario.consensus.user_maps
        self.rows = [self._made(row) for row in range(len(ids))]
        self.wants_links = any(cls.LINKS for cls in self.classes)
        self.in_range = [cls.HEARS == "in_range" for cls in self.classes]
        self.any_in_range = any(self.in_range)
        self.any_near = not all(self.in_range)

    def __bool__(self) -> bool:
        return bool(self.classes)

    def _made(self, row: int) -> list[GuardedFilter]:
        sensor = int(self.ids[row])
        return [
            GuardedFilter(cls, self.scenario, sensor, self.counts[row], name)
            for cls, name in zip(self.classes, self.names, strict=True)
        ]

    def reset(self, row: int) -> None:
        """Row `row` starts afresh: new instances of every filter."""
        self.rows[row] = self._made(row)

    def start(self, row: int, tick: int) -> None:
        for user in self.rows[row]:
            user.start(tick)

    def sense(
        self,
        rows: IntArray,
        tick: int,
        reading_at: IntArray,
        cells: IntArray,
        values: FloatArray,
        variances: FloatArray,
        *,
        skipped: bool = False,
    ) -> None:
        """Each row's readings (rows[k]'s at reading_at[k]:reading_at[k + 1]); `skipped`: of a
        tick the sensor will not run (real time)."""
        for k, row in enumerate(rows.tolist()):
            lo, hi = int(reading_at[k]), int(reading_at[k + 1])
            for user in self.rows[row]:
                call = user.skip if skipped else user.sense
                call(tick, cells[lo:hi], values[lo:hi], variances[lo:hi])

    def beacon_columns(self, rows: IntArray, tick: int) -> dict[str, Column]:
        """Each row's user section of its beacon, as columns."""
        parts = []
        for row in rows.tolist():
            made = {k: u.beacon(tick) for k, u in enumerate(self.rows[row])}
            parts.append(pack({k: s for k, s in made.items() if s is not None}) if made else {})
        return _columns(parts)

    def frame_columns(self, rows: IntArray, tick: int, round_: int) -> dict[str, Column]:
        """Each row's user section of its round frame, as columns."""
        parts = []
        for row in rows.tolist():
            made = {k: u.frame(tick, round_) for k, u in enumerate(self.rows[row])}
            parts.append(pack({k: s for k, s in made.items() if s is not None}))
        return _columns(parts)

    def heard_beacons(self, beacons: FrameTable, pair_row: IntArray, pair_frame: IntArray) -> None:
        """Give each row every neighbour's beacon part, in id order (pairs sorted by row, then
        sender)."""

        def give(user: GuardedFilter, _f: int, sender: int, section: Section) -> None:
            user.heard_beacon(sender, section)

        self._hand_out(beacons, pair_row, pair_frame, range(len(self.classes)), give)

    def begin_tick(
        self, rows: IntArray, tick: int, neighbours: Sequence[IntArray],
        receivers: Sequence[IntArray] | None,
    ) -> None:  # fmt: skip
        """N_i(t) of each row, then (if a filter wants them) D_i(t)."""
        for k, row in enumerate(rows.tolist()):
            for user in self.rows[row]:
                user.begin_tick(tick, neighbours[k])
                if receivers is not None:
                    user.links(tick, receivers[k])

    def receive(
        self,
        rows: IntArray,
        tick: int,
        round_: int,
        frames: FrameTable,
        near: tuple[IntArray, IntArray],
        heard: tuple[IntArray, IntArray],
    ) -> None:
        """The round's sections: from the neighbours' frames (`near`: (row, frame) pairs) to a
        filter that hears neighbours, from every frame heard (`heard`) to one that hears all
        in range; then each row's end of round."""

        def give(user: GuardedFilter, _f: int, sender: int, section: Section) -> None:
            user.receive(sender, section)

        slots = range(len(self.classes))
        if self.any_near:
            self._hand_out(frames, *near, [k for k in slots if not self.in_range[k]], give)
        if self.any_in_range:
            self._hand_out(frames, *heard, [k for k in slots if self.in_range[k]], give)
        for row in rows.tolist():
            for user in self.rows[row]:
                user.end_round(tick, round_)

    def receive_late(self, frames: FrameTable, pair_row: IntArray, pair_frame: IntArray) -> None:
        """Sections of frames of rounds gone by (real time), each sender's in the order sent."""

        def give(user: GuardedFilter, f: int, sender: int, section: Section) -> None:
            user.receive_late(sender, int(frames.tick[f]), int(frames.round[f]), section)

        self._hand_out(frames, pair_row, pair_frame, range(len(self.classes)), give)

    def _hand_out(
        self,
        frames: FrameTable,
        pair_row: IntArray,
        pair_frame: IntArray,
        slots: Sequence[int],
        give: Give,
    ) -> None:
        """`give` each row's filters in `slots` their section of each frame delivered to it,
        in pair order; each frame unpacked once."""
        if not slots or not len(pair_row) or not frames.has("user.sections"):
            return
        opened: dict[int, dict[int, Section]] = {}
        for row, f in zip(pair_row.tolist(), pair_frame.tolist(), strict=True):
            sections = opened.get(f)
            if sections is None:
                sections = opened[f] = unpack(_user_blocks(frames, f))
            if not sections:
                continue
            sender, mine = int(frames.sender[f]), self.rows[row]
            for slot in slots:
                if slot in sections:
                    give(mine[slot], f, sender, sections[slot])

    def end_tick(self, rows: IntArray, tick: int) -> None:
        for row in rows.tolist():
            for user in self.rows[row]:
                user.end_tick(tick)

    def forget(self, row: int, sender: int) -> None:
        for user in self.rows[row]:
            user.forget(sender)

    def state(self, row: int) -> dict[str, dict[str, FloatArray]]:
        """Each filter's state (by its map's name), for a checkpoint."""
        return {name: u.state() for name, u in zip(self.names, self.rows[row], strict=True)}

    def restore(self, row: int, state: dict[str, dict[str, NDArray[np.float64]]]) -> None:
        for name, user in zip(self.names, self.rows[row], strict=True):
            if state.get(name):
                user.restore(state[name])

    def estimate(self, row: int) -> dict[str, tuple[FloatArray, FloatArray]]:
        """Each filter's (map, confidence), by its map's name."""
        return {name: u.estimate() for name, u in zip(self.names, self.rows[row], strict=True)}


def _user_blocks(frames: FrameTable, f: int) -> dict[str, NDArray[np.generic]]:
    """Frame f's user blocks (views)."""
    out = {}
    for name in BLOCKS:
        col = frames.columns.get(name)
        if col is not None:
            lo, hi = int(col.starts[f]), int(col.starts[f + 1])
            if hi > lo:
                out[name] = col.values[lo:hi]
    return out


def _columns(parts: list[dict[str, NDArray[np.generic]]]) -> dict[str, Column]:
    """Columns of the user blocks of each row's packed section (rows in order)."""
    names = [b for b in BLOCKS if any(b in p for p in parts)]
    empty = RoundFrame.LAYOUT.by_name
    return {
        b: Column.of_parts([p.get(b, empty[b].empty) for p in parts], empty[b].empty) for b in names
    }
