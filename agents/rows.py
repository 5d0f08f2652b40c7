"""Gathers and scatters of rows of (C, 2) float arrays, at the speed of 1-D indexing.

The streaming filter keeps its mass, running sums and rho as (C, 2) arrays (y and z per cell)
and reads and writes them on a few hundred cells at a time, several times a round. numpy's
fancy indexing of rows of a 2-D array costs several times a `take`, and a scatter several
times a scatter into a 1-D array; with int32 indices (as cells travel) each costs half as much
again for the cast. The hot path keeps its indices as intp and goes through these helpers. A
C-contiguous (C, 2) float64 array is, byte for byte, C items of 16 bytes; `put_rows` writes it
as such (through a complex128 view, used only as a 16-byte container: no complex arithmetic
is done). The values are the very bytes `a[idx]` and `a[idx] = v` would read and write.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
Index = NDArray[np.intp]


def take_rows(a: FloatArray, idx: Index) -> FloatArray:
    """a[idx] for a (C, 2) float64 array: a new (len(idx), 2) array."""
    return a.take(idx, axis=0)


def put_rows(a: FloatArray, idx: Index, values: FloatArray) -> None:
    """a[idx] = values for a C-contiguous (C, 2) float64 array and (len(idx), 2) values."""
    rows = np.ascontiguousarray(values, dtype=np.float64).view(np.complex128)
    a.view(np.complex128).reshape(-1)[idx] = rows.reshape(-1)
