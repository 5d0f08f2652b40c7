"""When a streaming sensor shares a cell's mass: the event-triggered push rule, sans-IO.

Running-sums consensus stays exact whatever a sensor shares in a round, as long as what it
keeps and what it adds to its running sum sigma add up to what it held: a sensor may keep a
cell's whole mass (a self-weight of 1 on that cell) and its sigma there does not move. So a
sensor pushes a cell only when there is news, and a cell whose sigma did not move needs no
place in its frame (see `agents.streaming`). A sensor with receivers pushes cell c when

- it holds mass there (z > 0), and
- its estimate y/z of c moved by more than `tolerance` times the spread of its estimates
  (max - min over the cells it knows) since it last pushed c, or it never pushed c, or
- c's refresh is due: every `refresh` rounds, staggered over cells and sensors, so that mass
  held in a quiet region keeps mixing.

With tolerance 0 every cell with mass is pushed every round (plain running-sums consensus).
The rule is a pure function of the sensor's state and of (tick, round, sensor, cell), vectorised
over rows, so the reference simulation (every sensor a row) and a sensor node (one row) push the
same cells and stay equal to the last bit.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
PhaseArray = NDArray[np.int32]


def round_counter(tick: int, round_: int, rounds: int) -> int:
    """Consensus rounds since the mission began, counting this one (round_ is 1-based)."""
    return tick * rounds + round_ - 1


def estimates(mass: FloatArray, held: BoolArray | None = None) -> FloatArray:
    """y / z per row and cell; NaN where z is 0 (`held`: z > 0, if known already)."""
    y, z = mass[..., 0], mass[..., 1]
    out = np.full(y.shape, np.nan)
    np.divide(y, z, out=out, where=z > 0 if held is None else held)
    return out


def refresh_phase(ids: IntArray, n_cells: int, refresh: int) -> PhaseArray:
    """(rows, C): cell c of the row of sensor i is refreshed in the rounds k with
    (k + phase) % refresh == 0, phase = (c + i) % refresh: each round refreshes every
    `refresh`-th cell, the next round the next ones, and neighbours are staggered."""
    # int32 (refresh is at most 1e6): the phase is compared with every round's due residue
    return ((np.arange(n_cells)[None, :] + ids[:, None]) % refresh).astype(np.int32)


def push_cells(
    mass: FloatArray,
    last_pushed: FloatArray,
    sends: BoolArray,
    counter: int,
    phase: PhaseArray,
    tolerance: float,
    refresh: int,
) -> tuple[BoolArray, FloatArray]:
    """(push, estimate): which cells each row pushes this round, and its estimates now.

    `mass` is (rows, C, 2); `last_pushed` (rows, C) the estimate at each cell's last push (NaN:
    never pushed); `sends[row]` whether the row has receivers (a row without keeps it all);
    `phase` the rows' `refresh_phase`; `counter` the round's `round_counter`.
    """
    held = mass[..., 1] > 0
    est = estimates(mass, held)
    if tolerance == 0.0:
        push = held
    else:
        # fmax and fmin pass over the NaN of unknown cells; a row that knows nothing has none
        spread = np.fmax.reduce(est, axis=-1) - np.fmin.reduce(est, axis=-1)
        spread[~np.isfinite(spread)] = 0.0
        # NaN (never pushed) compares False, so it counts as moved: push = not still
        gap = np.subtract(est, last_pushed)
        push = np.less_equal(np.abs(gap, out=gap), (tolerance * spread)[:, None])
        np.logical_not(push, out=push)
        push |= phase == (-counter) % refresh  # or due
        push &= held
    push &= sends[:, None]
    return push, est
