"""broker_sim/lockstep.py's warm-up: a small copy of the mission, run and thrown away."""

from __future__ import annotations

from pathlib import Path

import pytest

from coopsense.broker_sim import lockstep
from coopsense.protocol.scenario import Scenario

GOSSIP = Path(__file__).parents[2] / "examples" / "gossip_filter.py"


@pytest.mark.parametrize(
    "extra",
    [
        {},
        {"consensus": {"maps": "all"}, "radio": {"loss": {"model": "bernoulli", "p": 0.3}}},
        {"consensus": {"user_filters": [f"{GOSSIP}:Gossip"]}},
    ],
)
def test_a_warm_up_runs_a_small_lockstep_copy_of_the_mission_and_leaves_it_as_it_was(
    extra: dict[str, object], monkeypatch: pytest.MonkeyPatch
) -> None:
    sc = Scenario.model_validate(
        {"seed": 4, "sensors": {"count": 12}, "emulator": {"timing": "realtime"}, **extra}
    )
    before = sc.model_dump()
    ran: list[tuple[Scenario, int]] = []
    real = lockstep.run_lockstep_inprocess

    def spy(copy: Scenario, ticks: int, *args: object, **kw: object) -> object:
        ran.append((copy, ticks))
        return real(copy, ticks, *args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(lockstep, "run_lockstep_inprocess", spy)
    lockstep.warm_up(sc)
    assert sc.model_dump() == before
    [(copy, ticks)] = ran
    assert ticks == lockstep.WARM_UP_TICKS
    assert copy.sensors.count == lockstep.WARM_UP_SENSORS
    assert copy.emulator.timing == "lockstep"
    assert copy.grid == sc.grid
    assert copy.consensus.user_filters == sc.consensus.user_filters
    assert copy.consensus.maps == sc.consensus.maps
