"""Verdicts on incoming messages, and the cheap vectorised checks that reach them.

A message that fails a check is dropped and counted under the `Rejected.reason` it raised; the
checks never raise anything else. They are shared by the control-plane messages
(`protocol.messages`) and the hot path's frames (`protocol.frames`).
"""

from __future__ import annotations

import operator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

# Arrays this short are checked faster as Python lists than by numpy's per-call overhead.
_SHORT = 16


class Rejected(ValueError):  # noqa: N818 - a verdict on a message, not a program error
    """A message that is dropped; `reason` is the counter it is counted under."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


@dataclass(frozen=True)
class Context:
    """What a receiver knows about the swarm, to check a message's ranges against."""

    n_sensors: int
    n_cells: int
    dims: int
    user_filters: int = 0  # how many user filters run (scenario.consensus.user_filters)


_UNSIGNED: dict[np.dtype[Any], np.dtype[Any]] = {
    np.dtype("<i4"): np.dtype("<u4"),
    np.dtype("<i8"): np.dtype("<u8"),
}


def ids_in(name: str, ids: NDArray[Any] | int, bound: int) -> None:
    """Raise Rejected('out-of-range') unless every id is in [0, bound)."""
    if type(ids) is int:
        if ids < 0 or ids >= bound:
            raise Rejected("out-of-range", f"{name} outside [0, {bound})")
        return
    arr = np.asarray(ids)
    if not arr.size:
        return
    if arr.size <= _SHORT:
        bad = not all(0 <= v < bound for v in arr.ravel().tolist())
    else:
        unsigned = _UNSIGNED.get(arr.dtype)
        if unsigned is not None and 0 <= bound <= 2 ** (8 * arr.dtype.itemsize - 1):
            # seen as unsigned, a negative id is at least 2**(bits-1), so one max says both
            bad = bool(np.maximum.reduce(arr.view(unsigned), axis=None) >= bound)
        else:
            bad = bool(arr.min() < 0 or arr.max() >= bound)
    if bad:
        raise Rejected("out-of-range", f"{name} outside [0, {bound})")


def strictly_increasing(name: str, values: NDArray[Any]) -> None:
    """Raise Rejected('invalid') unless each value is above the one before (a repeated cell or
    id would be credited twice)."""
    n = len(values)
    if n < 2:
        return
    if n <= _SHORT:
        items = values.tolist()
        ok = all(map(operator.lt, items, items[1:]))
    else:
        ok = bool((values[1:] > values[:-1]).all())
    if not ok:
        raise Rejected("invalid", f"{name} must be strictly increasing")


def sorted_ids_in(name: str, values: NDArray[Any], bound: int) -> None:
    """Strictly increasing and in [0, bound): `strictly_increasing` and `ids_in` at once (for
    a strictly increasing array the ends bound everything between them)."""
    n = len(values)
    if not n:
        return
    if n <= _SHORT:
        items = values.tolist()
        ok = all(map(operator.lt, items, items[1:]))
        first, last = items[0], items[-1]
    else:
        ok = bool((values[1:] > values[:-1]).all())
        first, last = int(values[0]), int(values[-1])
    if not ok:
        raise Rejected("invalid", f"{name} must be strictly increasing")
    if first < 0 or last >= bound:
        raise Rejected("out-of-range", f"{name} outside [0, {bound})")


def increasing_in_blocks(name: str, values: NDArray[Any], sizes: NDArray[Any]) -> None:
    """Strictly increasing within each block of `sizes` consecutive values (sum(sizes) ==
    len(values) is the caller's check)."""
    if len(values) < 2:
        return
    step_up = values[1:] > values[:-1]
    if len(sizes) <= 1:  # one block (a frame's one user filter, say): no starts to skip
        if not step_up.all():
            raise Rejected("invalid", f"{name} must be strictly increasing within each block")
        return
    starts = np.cumsum(sizes)[:-1]
    starts = starts[(starts > 0) & (starts < len(values))]
    step_up[starts - 1] = True  # a block's first value need not exceed the one before it
    if not step_up.all():
        raise Rejected("invalid", f"{name} must be strictly increasing within each block")


def all_finite(values: NDArray[np.float64]) -> bool:
    """No NaN or infinity in a float array (flat, `all` takes its quicker path)."""
    return bool(np.isfinite(values.ravel()).all())


def finite(name: str, values: NDArray[np.float64]) -> None:
    if values.size and not all_finite(values):
        raise Rejected("non-finite", f"{name} holds a NaN or an infinity")


def at_least(name: str, values: NDArray[Any], low: int) -> None:
    """Raise Rejected('invalid') if a value is below `low`."""
    if not values.size:
        return
    least = min(values.ravel().tolist()) if values.size <= 4 * _SHORT else int(values.min())
    if least < low:
        raise Rejected("invalid", f"{name} must be at least {low}")
