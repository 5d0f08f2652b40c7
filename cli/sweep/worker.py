"""A local worker process of a sweep: missions in over a pipe, outcomes out, one at a time
(each mission's index first, as it starts it).

This module imports nothing heavy at its top, so that the worker can pin the numeric
libraries to one thread before numpy loads: one mission per core, as Dask's nanny pins its
workers too (its `pre-spawn-environ`), so both run the very same arithmetic.
"""

from __future__ import annotations

import os
import signal
from multiprocessing.connection import Connection

# one thread per worker process for the numeric libraries, set before numpy is imported
ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def worker_main(conn: Connection) -> None:
    """Run the missions `conn` sends until it sends None (or closes), sending each Outcome."""
    os.environ.update(ONE_THREAD)
    # Ctrl-C goes to the whole process group: the parent decides, and ends its workers itself
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from coopsense.cli.sweep.mission import run_mission  # noqa: PLC0415 - after the pinning

    while True:
        try:
            mission = conn.recv()
        except EOFError:  # the parent is gone
            return
        if mission is None:
            return
        conn.send(mission.index)  # started: from now on, dying is this mission's failure
        conn.send(run_mission(mission))
