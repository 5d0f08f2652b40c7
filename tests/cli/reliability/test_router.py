"""The router killed and restarted mid-mission (cli/reliability/router.py), with the router, the
world and the sensor workers as real processes: every part reconnects by itself and lockstep
loses nothing; its maps equal the reference's bit for bit."""

import pytest

from coopsense.cli.reliability.router import router_restarted
from coopsense.protocol.scenario import Scenario

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

# long enough that the mission is still under way when the router is back (about 40 ticks a
# second here on an idle machine)
SMALL = Scenario.model_validate({"seed": 3, "ticks": 600, "sensors": {"count": 4}})


def test_a_lockstep_mission_rides_out_a_router_restart_and_equals_the_reference() -> None:
    check = router_restarted(SMALL, "restart", kill_at=100, gap=3.0)
    assert check.happened, f"no part saw the router come back: {check.measured}"
    assert check.held, f"the criterion did not hold: {check.measured}"
    assert check.measured["sensors declared gone"] == 0
    assert check.measured["maps and trajectories equal the reference's"] is True


REALTIME = Scenario.model_validate(
    {
        "seed": 3,
        "ticks": 160,
        "sensors": {"count": 4},
        "consensus": {"quiet_ticks": 40},
        "emulator": {"timing": "realtime", "tick_rate": 4.0},
    }
)


def test_a_realtime_mission_counts_the_gap_of_a_router_restart_and_loses_only_its_ticks() -> None:
    check = router_restarted(REALTIME, "restart-rt", kill_at=40, gap=3.0)
    assert check.happened, f"no gap was counted, or no part saw the router back: {check.measured}"
    assert check.held, f"the criterion did not hold: {check.measured}"
    assert check.measured["sensors declared gone"] == 0
    missed, gap = check.measured["ticks missed per sensor (the gap's ticks)"].split(" ")
    assert float(missed) >= float(gap.strip("()")) - 1  # the gap's ticks, at least
