"""agents/user_rows.py: every row's user filters, called in the interface's order and fed what a
node would get: here in the reference, its readings, its neighbours by the true positions,
their frames in id order."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from coopsense.agents.filter_api import SensorFilter
from coopsense.broker_sim.reference import ReferenceSimulation
from coopsense.protocol.scenario import Scenario

Floats = NDArray[np.float64]


class Recorder(SensorFilter):
    """Sends its id on cell 0 every round; records every call."""

    ARRAYS: ClassVar[Mapping[str, int]] = {"me": 1}

    def __init__(self, scenario: Scenario, sensor_id: int) -> None:
        super().__init__(scenario, sensor_id)
        self.calls: list[tuple[object, ...]] = []

    def sense(self, tick: int, cells: NDArray[np.int64], values: Floats, variances: Floats) -> None:
        self.calls.append(("sense", tick, cells.tolist()))

    def begin_tick(self, tick: int, neighbours: NDArray[np.int64]) -> None:
        self.calls.append(("begin", tick, neighbours.tolist()))

    def frame(self, tick: int, round_: int) -> tuple[NDArray[np.int64], Mapping[str, Floats]]:
        return np.array([0]), {"me": np.array([float(self.sensor_id)])}

    def receive(self, sender: int, cells: NDArray[np.int64], arrays: Mapping[str, Floats]) -> None:
        assert arrays["me"].tolist() == [float(sender)]
        self.calls.append(("receive", sender))

    def end_round(self, tick: int, round_: int) -> None:
        self.calls.append(("end_round", tick, round_))

    def end_tick(self, tick: int) -> None:
        self.calls.append(("end_tick", tick))

    def estimate(self) -> tuple[Floats, Floats]:
        return np.zeros(self.n_cells), np.zeros(self.n_cells)


def test_each_sensor_hears_its_neighbours_by_the_true_positions_in_id_order_each_round() -> None:
    here = Path(__file__).resolve()
    sc = Scenario.model_validate(
        {"seed": 4, "sensors": {"count": 6}, "consensus": {"user_filters": [f"{here}:Recorder"]}}
    )
    sim = ReferenceSimulation(sc)
    users = sim.rows.users
    ticks = 3
    positions = []
    for _ in range(ticks):
        positions.append(sim.q.copy())
        sim.step()
    r, rounds = sc.sensors.comm_range, sc.consensus.iterations
    heard = False
    for i, mine in enumerate(users.rows):
        guarded = mine[0]
        # the reference loaded this file as a module of its own: a Recorder of that module
        assert type(guarded.filter).__name__ == "Recorder"
        calls = vars(guarded.filter)["calls"]
        want: list[tuple[object, ...]] = []
        for t, q in enumerate(positions):
            near = [j for j in range(6) if j != i and np.linalg.norm(q[j] - q[i]) <= r]
            cells = [c for c in calls if c[:2] == ("sense", t)]
            assert len(cells) == 1
            want += [cells[0], ("begin", t, near)]
            for round_ in range(1, rounds + 1):
                want += [*(("receive", j) for j in near), ("end_round", t, round_)]
            want.append(("end_tick", t))
        assert calls == want, i
        heard = heard or any(c[0] == "receive" for c in calls)
    assert heard  # someone was heard
