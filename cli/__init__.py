"""coopsense: cli.

Every process the command line starts (the world, the radio, the sensor hosts, the benchmarks)
runs small matrix products beside the other parts of a swarm on few cores. OpenBLAS's worker
threads then only spin beside them: the reference took 0.31 ms of CPU per sensor-tick with
them and 0.20 without, and ran faster too (20 sensors, 2 cores). So, unless the environment
says otherwise, OpenBLAS gets one thread; this runs before anything of ours imports numpy.
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
