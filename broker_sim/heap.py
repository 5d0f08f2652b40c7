"""Keep the memory numpy frees in the process, for the next round's temporaries to reuse.

The reference's hot loop allocates the same large temporaries every consensus round (a
(sensors, cells) array of estimates, a difference, a mask...). glibc's malloc serves a block
above its mmap threshold (128 KiB at first) with fresh pages and unmaps them on free, and
trims the top of the heap back to the kernel once more than twice that is free, so every
round faults its pages in again: at 40 sensors x 1,681 cells that was 51,000 page faults in
300 ticks and about a quarter of the run (`coopsense bench reference` measures it). Raising the
thresholds keeps freed blocks mapped; the peak resident set is unchanged (the same blocks are
live at the peak either way), and the numbers computed are the same to the bit.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools

# mallopt parameters (glibc's malloc.h)
M_TRIM_THRESHOLD = -1
M_TOP_PAD = -2
M_MMAP_THRESHOLD = -3
MiB = 1 << 20

TOP_PAD_BYTES = 64 * MiB  # grown and kept at the top of the heap at each extension
TRIM_THRESHOLD_BYTES = 128 * MiB  # free memory at the top kept rather than given back
MMAP_THRESHOLD_BYTES = 64 * MiB  # blocks from the heap below this, mapped alone above it


@functools.cache
def retain_freed_memory() -> bool:
    """Set glibc's malloc to keep freed memory for reuse (once per process); False where the
    C library is not glibc or refuses, which changes nothing but speed."""
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    settings = (
        (M_TOP_PAD, TOP_PAD_BYTES),
        (M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES),
        (M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES),
    )
    return all(mallopt(param, value) == 1 for param, value in settings)
