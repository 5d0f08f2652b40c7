"""coopsense: a cooperative-sensing mobile sensor network, emulated over Eclipse Zenoh.

The one import name of the project. Its parts live in the repository's top-level folders and
install under this name (see pyproject.toml's package-dir mapping):

- `coopsense.protocol`: the wire contract (scenario, messages, frames, keys, access rules, bus);
- `coopsense.agents`: the sensors' mathematics and the sensor actors;
- `coopsense.broker_sim`: the world, the radio, the fusion centre and the reference simulation;
- `coopsense.cli`: the `coopsense` command line, the mission library, benchmarks and reports.

In a checkout, this folder holds links to those folders so that `coopsense.*` imports (and
mypy checks) the very files of the checkout; nothing imports them by their folder names.

The Python API (`coopsense.api`) is here too, loaded on first use so that the command line
starts without it:

    import coopsense
    sc = coopsense.load_scenario(Path("my.toml"))   # or coopsense.Scenario.model_validate({...})
    ref = coopsense.simulate(sc)                     # the reference simulation
    live = coopsense.emulate(sc)                     # over Zenoh, in worker processes
    print(coopsense.rmse(live.maps["stream"], sc))   # each sensor's map RMSE
    class MyFilter(coopsense.SensorFilter): ...      # a filter of your own (agents/filter_api.py)
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from coopsense.agents.filter_api import SensorFilter
    from coopsense.api import emulate, rmse, simulate
    from coopsense.broker_sim.field import truth
    from coopsense.broker_sim.reference import ReferenceResult
    from coopsense.cli.mission.orchestrate import EmulatorResult
    from coopsense.protocol.scenario import Scenario, load_scenario

_API = {
    "SensorFilter": "coopsense.agents.filter_api",
    "Scenario": "coopsense.protocol.scenario",
    "load_scenario": "coopsense.protocol.scenario",
    "simulate": "coopsense.api",
    "emulate": "coopsense.api",
    "truth": "coopsense.broker_sim.field",
    "rmse": "coopsense.api",
    "ReferenceResult": "coopsense.broker_sim.reference",
    "EmulatorResult": "coopsense.cli.mission.orchestrate",
}
__all__ = [
    "EmulatorResult",
    "ReferenceResult",
    "Scenario",
    "SensorFilter",
    "emulate",
    "load_scenario",
    "rmse",
    "simulate",
    "truth",
]


def __getattr__(name: str) -> Any:
    """The API's names, imported on first use."""
    if name not in _API:
        raise AttributeError(f"module 'coopsense' has no attribute {name!r}")
    value = getattr(importlib.import_module(_API[name]), name)
    globals()[name] = value
    return value
