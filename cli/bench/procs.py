"""What a mission costs in CPU: the worker processes' over Zenoh, the reference's in this one.

`ProcSampler` samples /proc for the workers of a swarm (their command lines name it) while a
mission runs: the CPU time of all of them over time, and each one's peak resident memory.
`reference_cpu_per_sensor_tick` runs the same scenario in the reference simulation in this
process and says what it costs per sensor and tick, so a benchmark states the emulator's cost
as a ratio measured in the same command, which holds on a faster or slower machine alike.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from pathlib import Path

from coopsense.broker_sim.reference import run_reference
from coopsense.protocol.scenario import Scenario


class ProcSampler:
    """Samples /proc for the worker processes whose command line names the swarm: each one's
    peak resident memory, and the CPU time of all of them over time."""

    def __init__(self, marker: str) -> None:
        self.marker = marker.encode()
        self.peak: dict[int, int] = {}
        self.sensor_pids: set[int] = set()
        self.cpu: list[tuple[float, float]] = []  # (monotonic time, CPU seconds of all)
        self._hz = os.sysconf("SC_CLK_TCK")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> ProcSampler:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        while not self._stop.wait(0.2):
            total = 0.0
            for proc in Path("/proc").iterdir():
                if proc.name.isdigit():
                    with contextlib.suppress(OSError, ValueError, IndexError):
                        total += self._sample(proc)
            self.cpu.append((time.monotonic(), total))

    def _sample(self, proc: Path) -> float:
        cmd = (proc / "cmdline").read_bytes()
        if self.marker not in cmd:
            return 0.0
        pid = int(proc.name)
        if b"\0agents\0" in cmd:
            self.sensor_pids.add(pid)
        for line in (proc / "status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                self.peak[pid] = max(self.peak.get(pid, 0), int(line.split()[1]) * 1024)
        fields = (proc / "stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / self._hz  # utime + stime

    def cpu_between(self, start: float, end: float) -> float:
        """CPU seconds all workers used from `start` to `end` (nearest samples inside)."""
        inside = [c for t, c in self.cpu if start <= t <= end]
        return inside[-1] - inside[0] if len(inside) > 1 else 0.0

    @property
    def sensor_rss_mib(self) -> float:
        return sum(v for pid, v in self.peak.items() if pid in self.sensor_pids) / 2**20


def swarm_marker(swarm: str) -> str:
    """What the command line of every worker of swarm `swarm` holds."""
    return f"--swarm\0{swarm}\0"


def reference_cpu_per_sensor_tick(scenario: Scenario, ticks: int) -> float:
    """CPU milliseconds per sensor and tick of `ticks` ticks of the scenario in the reference
    simulation, in this process (after a short warm-up: imports and compiled kernels load
    once, in a worker as here)."""
    run_reference(scenario, ticks=2, metrics_every=0)
    start = time.process_time()
    run_reference(scenario, ticks=ticks, metrics_every=0)
    return 1000 * (time.process_time() - start) / (ticks * scenario.sensors.count)
