"""broker_sim.heap: freed memory stays mapped for the next round's temporaries."""

from __future__ import annotations

import subprocess
import sys

# One round of the hot loop's shape: two live temporaries of 525 KiB (40 x 1,681 floats),
# above malloc's mmap threshold, freed together; 100 rounds, counting the page faults.
ROUNDS = """
import resource, sys
import numpy as np
if sys.argv[1] == "retain":
    from coopsense.broker_sim.heap import retain_freed_memory
    assert retain_freed_memory()
x = np.ones((40, 1681))
def one_round():
    return np.abs(x - x) <= 1.0
one_round()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(100):
    one_round()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(mode: str) -> int:
    # a process of its own each: the setting is process-wide, and other tests may have made it
    run = subprocess.run(
        [sys.executable, "-c", ROUNDS, mode], capture_output=True, text=True, timeout=60, check=True
    )
    return int(run.stdout)


def test_temporaries_freed_each_round_fault_no_pages_in_once_retained() -> None:
    default, retained = _faults("default"), _faults("retain")
    # by default each round maps its pages afresh: about 130 faults a temporary
    assert default > 100 * 100
    assert retained < default / 100
