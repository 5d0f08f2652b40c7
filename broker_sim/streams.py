"""Counter-based random numbers: every draw is a pure function of its coordinates.

A stateful generator gives different numbers when the same draws are made in another order or
in another process. Here a draw is hash(seed, stream, coordinates...), so the noise of sensor i at
tick t, or the fate of the frame j -> i at (tick, round), is the same in the reference simulation,
in a one-process emulator and in a swarm spread over machines. The hash is splitmix64's
finaliser (Steele, Lea, Flood 2014), applied over the coordinates in turn.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)


class Stream(IntEnum):
    """Independent families of draws: the same coordinates in two streams are unrelated."""

    NOISE = 1
    LOSS = 2
    GILBERT_ELLIOTT = 3
    START = 4
    JITTER = 5
    CHANNEL = 6


def _mix(z: NDArray[np.uint64]) -> NDArray[np.uint64]:
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


def hash64(seed: int, stream: Stream, *coords: ArrayLike) -> NDArray[np.uint64]:
    """64-bit hash of (seed, stream, coords...), broadcast over the coordinate arrays."""
    with np.errstate(over="ignore"):
        h = _mix(np.asarray([seed & 0xFFFFFFFFFFFFFFFF], dtype=np.uint64) + _GOLDEN)
        h = _mix(h ^ (np.uint64(int(stream)) * _GOLDEN))
        for c in coords:
            h = _mix(h + _GOLDEN + np.asarray(c).astype(np.int64).view(np.uint64) * _M2)
    return h


def uniform(seed: int, stream: Stream, *coords: ArrayLike) -> NDArray[np.float64]:
    """Uniform draws in the open interval (0, 1)."""
    h = hash64(seed, stream, *coords)
    return ((h >> _S11).astype(np.float64) + 0.5) * (1.0 / 9007199254740992.0)


def normal(seed: int, stream: Stream, *coords: ArrayLike) -> NDArray[np.float64]:
    """Standard normal draws by Box-Muller from two uniforms of the same coordinates."""
    u1 = uniform(seed, stream, *coords, 0)
    u2 = uniform(seed, stream, *coords, 1)
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)
