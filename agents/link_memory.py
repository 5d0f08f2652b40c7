"""What a sensor remembers of the others it hears, to choose whom it sends its running sums to.

The reference keeps one row per sensor, a sensor node just its own; both choose with
`LinkMemory.receivers`, so they choose alike. The real-time flock also places late neighbours
from it (`LinkMemory.guess`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

NEVER = -(2**40)  # a tick long before any mission


class LinkMemory:
    """What hearers (rows) remember of every sensor (columns), to choose whom they send to.

    The reference keeps one row per sensor, a sensor node just its own; both choose with
    `receivers`, so they choose alike.
    """

    def __init__(self, rows: int, n: int, dims: int) -> None:
        self.last_heard = np.full((rows, n), NEVER, dtype=np.int64)  # any frame, last tick
        self.last_missed = np.full((rows, n), NEVER, dtype=np.int64)  # expected, lost or late
        self.beacon_tick = np.full((rows, n), NEVER, dtype=np.int64)
        self.beacon_q = np.zeros((rows, n, dims))
        self.beacon_p = np.zeros((rows, n, dims))

    def note_beacons(
        self, t: int, rows: IntArray, cols: IntArray, q: FloatArray, p: FloatArray
    ) -> None:
        """Row `rows[k]` heard the beacon of `cols[k]`, which put it at q[k] moving at p[k]."""
        self.last_heard[rows, cols] = t
        self.beacon_q[rows, cols] = q
        self.beacon_p[rows, cols] = p
        self.beacon_tick[rows, cols] = t

    def gone(self, cols: IntArray) -> None:
        """The sensors `cols` are gone (their token went: crashed, frozen): forget when they
        were heard, so that no hold keeps them among the receivers and no late beacon in the
        flock; a beacon heard from one again brings it back."""
        self.last_heard[:, cols] = NEVER
        self.beacon_tick[:, cols] = NEVER

    def guess(self, t: int, dt: float, rows: IntArray | slice = slice(None)) -> FloatArray:
        """(rows, n, dims): where each sensor's last beacon, dead-reckoned, puts it at tick t,
        for the memory rows `rows` (default: all)."""
        q, p, at = self.beacon_q[rows], self.beacon_p[rows], self.beacon_tick[rows]
        return q + p * (dt * (t - at))[..., None]

    def receivers(
        self,
        t: int,
        q: FloatArray,
        me: IntArray,
        hold: int,
        r: float,
        dt: float,
        *,
        rows: IntArray | slice = slice(None),
        late_beacons: bool = False,
    ) -> BoolArray:
        """(rows, n): column i is in the row's D this tick, for the memory rows `rows`
        (default: all); `me[k]` is the k-th row's own column, q[k] its position.

        i is in D if its beacon was heard this tick; or, over a lost beacon, for up to `hold`
        ticks, if that link lost frames lately and i's last beacon, dead-reckoned, puts it
        within 0.9 r of the hearer at q[row] (a hold on a clean link would strand shares sent
        to a sensor that has really left). With `late_beacons` (real time) a beacon of one of
        the two ticks before, heard in time or late, also counts if it puts i within 0.9 r and
        that link was late or lossy in those ticks: a sensor whose beacons are always late is
        not shut out of the consensus, and one that left a clean link is not sent shares it
        will never hear (they would be stranded until the two meet again).
        """
        at, heard, missed = self.beacon_tick[rows], self.last_heard[rows], self.last_missed[rows]
        now = at == t
        recent = (heard >= t - hold + 1) & (missed >= t - hold)
        if late_beacons:
            recent |= (at >= t - 2) & (missed >= t - 2)
        near = np.linalg.norm(self.guess(t, dt, rows) - q[:, None, :], axis=-1) <= 0.9 * r
        chosen = now | (recent & near)
        chosen[np.arange(len(me)), me] = False
        return np.asarray(chosen, dtype=bool)
