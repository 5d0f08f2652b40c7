"""`coopsense bench startup`: what starting the command line costs, as the wall time of a
fresh process that prints the root help (`coopsense --help`), as CI runs it
(PYTHONDONTWRITEBYTECODE=1: no bytecode written, so none of ours is cached unless it was
already), the median and the worst of `runs`."""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time
from typing import Any

TARGET_SECONDS = 0.5


def bench_startup(runs: int = 9) -> dict[str, Any]:
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    seconds = []
    for _ in range(runs):
        started = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "coopsense", "--help"],
            capture_output=True,
            check=True,
            env=env,
            timeout=60,
        )
        seconds.append(time.perf_counter() - started)
    return {
        "runs": runs,
        "median_s": statistics.median(seconds),
        "worst_s": max(seconds),
        "target_s": TARGET_SECONDS,
        "holds": statistics.median(seconds) <= TARGET_SECONDS,
    }
