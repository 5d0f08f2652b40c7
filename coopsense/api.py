"""The Python API: a scenario in, a mission's result out, in the reference or over Zenoh.

>>> import coopsense
>>> sc = coopsense.Scenario.model_validate({"sensors": {"count": 6}, "ticks": 40})
>>> result = coopsense.simulate(sc)
>>> coopsense.rmse(result.maps["stream"], sc).shape
(6,)

`simulate` runs the vectorised reference simulation in this process; `emulate` runs the
mission as `coopsense run` does (an embedded Zenoh router on loopback, the world, radio and
fusion centre and the sensors in worker processes), in lockstep or in real time as the
scenario's `emulator.timing` says. Both results hold `maps` (filter -> (sensors, cells), NaN
where a sensor knows nothing), `centralized` (the fusion centre's map), `trajectory` (ticks,
sensors, dims) and the `scenario`; in lockstep the two are equal bit for bit.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from coopsense.broker_sim import metrics
from coopsense.broker_sim.field import truth
from coopsense.broker_sim.reference import ReferenceResult, run_reference
from coopsense.cli.mission.orchestrate import EmulatorResult, run_emulated
from coopsense.protocol.scenario import Scenario

FloatArray = NDArray[np.float64]
Progress = Callable[[int, int], None]


def simulate(
    scenario: Scenario | None = None,
    *,
    maps: Sequence[str] | None = None,
    progress: Progress | None = None,
) -> ReferenceResult:
    """The mission of `scenario` (None: the paper's) in the reference simulation, with the
    radio's losses as the emulator has them; `maps`: the filters to run (None: the
    scenario's `consensus.maps`); `progress(done, total)` is told of every tick."""
    sc = scenario if scenario is not None else Scenario()
    return run_reference(sc, with_loss=True, filters=maps, progress=progress)


def emulate(
    scenario: Scenario | None = None, *, procs: int | None = None, progress: Progress | None = None
) -> EmulatorResult:
    """The mission of `scenario` (None: the paper's) over Zenoh, its sensors in `procs`
    worker processes (None: the cores the world and the radio leave, at least one). Raises
    `coopsense.cli.mission.supervisor.MissionFailedError` if a part fails for good,
    `coopsense.cli.mission.stops.MissionStoppedError` if a Stop sent by another tool ends the
    mission first. Not from inside a running event loop: `await run_emulated(...)` there."""
    sc = scenario if scenario is not None else Scenario()
    return asyncio.run(run_emulated(sc, procs=procs, progress=progress))


def rmse(
    maps: FloatArray, scenario: Scenario, observed: NDArray[np.bool_] | None = None
) -> FloatArray:
    """Each map's RMSE against the true field (a map of (cells,) or maps of (sensors, cells)),
    over the cells `observed` (None: every cell); an unknown cell (NaN) counts as 0."""
    seen = np.ones(scenario.grid.n_cells, dtype=bool) if observed is None else observed
    return metrics.map_rmse(maps, truth(scenario), seen)
