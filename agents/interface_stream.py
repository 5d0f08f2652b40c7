"""The built-in streaming filter (DESIGN.md §3.4) as a `SensorFilter`: the interface carries it.

A sensor node runs the streaming filter through blocks of its own in the round frame, and the
reference runs it vectorised over the swarm's links. `StreamFilter` is the same filter written
against the interface a user's filter has, and nothing more: the same running sums
(`agents.stream_rows.StreamRows`, one row) fed the same readings and frames in the same order, so
in lockstep its map equals the built-in `stream` to the last bit, in the reference and in the
emulator. Run it as any user filter: `--filter stream_via_interface` (an entry point of ours)
or `--filter path/to/interface_stream.py:StreamFilter`.

What the streaming filter needs beyond a per-tick filter, the interface hands over: frames
from every sensor in range, not only N_i (HEARS "in_range"); whom to send to, D_i(t), chosen
by the link rule from the beacons heard (LINKS); its frame's records that are not rows per cell
(receivers with their links' epochs and bases, what it took from whom, baselines, the close
handshake) as free-form arrays (LISTS, named as the built-in's blocks `stream.<name>`);
`start` (its first tick: links into it born before were a previous incarnation's), `forget`
(a neighbour gone or of a new incarnation: undone), `skip` and `receive_late` (real time), and
its own readings in a checkpoint (`state`, `restore`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import ClassVar, Literal

import numpy as np

from coopsense.agents.filter_api import Arrays, FloatArray, Frame, IntArray, SensorFilter
from coopsense.agents.stream_rows import StreamRows
from coopsense.protocol.frame_table import FrameTable
from coopsense.protocol.frames import RoundFrame
from coopsense.protocol.scenario import Scenario

_PREFIX = "stream."
_PER_CELL = ("stream.cells", "stream.sigma")  # the cells, and the running sums on them
# every other block of the built-in's, as a list of the same dtype and width
_LISTS = {
    b.name.removeprefix(_PREFIX): ("float64" if b.np_dtype == np.float64 else "int64", b.width)
    for b in RoundFrame.LAYOUT.order
    if b.name.startswith(_PREFIX) and b.name not in _PER_CELL
}


class StreamFilter(SensorFilter):
    """Streaming ratio consensus with running sums: (y / z, z) of the mass held."""

    ARRAYS: ClassVar[Mapping[str, int]] = {"sigma": 2}
    LISTS: ClassVar[Mapping[str, tuple[str, int]]] = _LISTS
    HEARS: ClassVar[Literal["neighbours", "in_range"]] = "in_range"
    LINKS: ClassVar[bool] = True

    def __init__(self, scenario: Scenario, sensor_id: int) -> None:
        super().__init__(scenario, sensor_id)
        self.stream = StreamRows.of(scenario, np.array([sensor_id], dtype=np.int64))
        self.receivers = np.zeros((1, scenario.sensors.count), dtype=bool)
        self.now, self.round = 0, 0  # the tick and round under way
        self.heard: list[RoundFrame] = []

    def start(self, tick: int) -> None:
        self.stream.start(0, tick)

    def sense(self, tick: int, cells: IntArray, values: FloatArray, variances: FloatArray) -> None:
        self.now = tick
        self.stream.inject(np.zeros(len(cells), dtype=np.int64), cells, values, variances)

    def skip(self, tick: int, cells: IntArray, values: FloatArray, variances: FloatArray) -> None:
        self.sense(tick, cells, values, variances)

    def links(self, tick: int, receivers: IntArray) -> None:
        self.receivers[:] = False
        self.receivers[0, receivers] = True

    def frame(self, tick: int, round_: int) -> Frame:
        self.round = round_
        columns = self.stream.send(_ROW, tick, round_, self.receivers)
        sent = {name: col.of(0) for name, col in columns.items()}
        lists = {
            k: sent.get(_PREFIX + k, RoundFrame.LAYOUT.by_name[_PREFIX + k].empty) for k in _LISTS
        }
        return sent["stream.cells"], {"sigma": sent["stream.sigma"]} | lists

    def receive(self, sender: int, cells: IntArray, arrays: Arrays) -> None:
        self.heard.append(_as_frame(sender, self.now, self.round, cells, arrays))

    def end_round(self, tick: int, round_: int) -> None:
        """Credit every frame of the round at once, senders in id order, as a node does."""
        heard, self.heard = self.heard, []
        self._credit(heard, tick)

    def receive_late(
        self, sender: int, tick: int, round_: int, cells: IntArray, arrays: Arrays
    ) -> None:
        self._credit([_as_frame(sender, tick, round_, cells, arrays)], self.now)

    def _credit(self, frames: list[RoundFrame], tick: int) -> None:
        if frames:
            table = FrameTable.of_frames(frames, RoundFrame.LAYOUT)
            k = np.arange(len(frames), dtype=np.int64)
            self.stream.receive(table, np.zeros(len(frames), dtype=np.int64), k, tick)

    def forget(self, sender: int) -> None:
        self.stream.undo(0, sender)

    def state(self) -> Mapping[str, FloatArray]:
        return {"own": self.stream.own[0]}

    def restore(self, state: Mapping[str, FloatArray]) -> None:
        own = state["own"]
        if own.shape != (self.n_cells, 2) or not np.isfinite(own).all() or (own[:, 1] < 0).any():
            raise ValueError("a checkpoint's own readings that do not fit this sensor")
        self.stream.restore(0, own)

    def estimate(self) -> tuple[FloatArray, FloatArray]:
        est, conf = self.stream.estimate(_ROW)
        return est[0], conf[0]


_ROW = np.zeros(1, dtype=np.int64)


def _as_frame(sender: int, tick: int, round_: int, cells: IntArray, arrays: Arrays) -> RoundFrame:
    """The frame the built-in's blocks would have made, for `StreamRows.receive`."""
    blocks = {"stream.cells": cells, "stream.sigma": arrays["sigma"]}
    blocks |= {_PREFIX + k: arrays[k] for k in _LISTS}
    return RoundFrame(sender, tick, blocks, round_=round_)
