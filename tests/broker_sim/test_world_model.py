"""The world's bookkeeping of who takes part and of the faults, sans-IO: no transport, no clock
(the wall time is whatever the test says)."""

from __future__ import annotations

import numpy as np

from coopsense.broker_sim.world_model import WorldModel
from coopsense.protocol.frames import ControlMsg
from coopsense.protocol.messages import Fault
from coopsense.protocol.scenario import Scenario


def world() -> WorldModel:
    return WorldModel(Scenario.model_validate({"seed": 3, "ticks": 20, "sensors": {"count": 4}}))


def ticked(model: WorldModel) -> list[int]:
    """Open the current tick: the sensors that get it."""
    ticks, _, _ = model.begin_tick()
    return [t.sensor for t in ticks]


def run_tick(model: WorldModel, wall: float = 0.0) -> list[int]:
    """One whole tick as the shell drives it, with no controls: the sensors that got it."""
    model.apply_due(wall)
    model.rejoin(wall)
    got = ticked(model)
    model.end_tick()
    return got


def kinds(model: WorldModel) -> list[tuple[str, list[int], int]]:
    return [(f["kind"], f["sensors"], f["tick"]) for f in model.faults]


def test_a_kill_at_tick_2_leaves_the_sensor_out_from_tick_2_and_is_logged_once() -> None:
    model = world()
    kill = Fault(kind="kill", sensors=[2], at_tick=2)
    ack = model.take(kill)
    assert ack.taken
    assert ack.part == "world"
    assert "scheduled for tick 2" in ack.detail
    assert run_tick(model) == [0, 1, 2, 3]
    assert run_tick(model) == [0, 1, 2, 3]
    assert model.apply_due(7.5) == [kill]
    assert ticked(model) == [0, 1, 3]
    assert model.faults == [{"tick": 2, "wall": 7.5, **kill.model_dump(mode="json")}]
    assert model.apply_due(8.0) == []


def test_a_fault_with_no_tick_applies_at_the_tick_it_is_heard() -> None:
    model = world()
    run_tick(model)
    model.take(Fault(kind="kill", sensors=[0, 1]))
    model.apply_due(0.0)
    assert ticked(model) == [2, 3]
    assert kinds(model) == [("kill", [0, 1], 1)]


def test_a_sensor_whose_token_went_is_no_longer_waited_for() -> None:
    model = world()
    ticked(model)
    assert model.on_token("sensor/1", alive=False, wall=1.5) == 1
    assert model.missing() == [0, 2, 3]
    assert model.faults == [{"tick": 0, "wall": 1.5, "kind": "gone", "sensors": [1]}]


def test_a_sensor_whose_token_came_back_ticks_again_from_the_next_tick_only() -> None:
    model = world()
    run_tick(model)
    model.on_token("sensor/1", alive=False, wall=1.0)
    assert model.on_token("sensor/1", alive=True, wall=1.2) is None
    assert not model.live[1]  # not in the tick under way
    model.end_tick()
    assert model.rejoin(2.0) == [1]
    assert ticked(model) == [0, 1, 2, 3]
    assert model.rejoin(2.1) == []
    model.on_token("sensor/1", alive=False, wall=2.2)  # gone again: no token, no way back
    assert model.rejoin(2.3) == []
    assert kinds(model) == [("gone", [1], 1), ("back", [1], 2), ("gone", [1], 2)]


def test_a_token_of_a_sensor_in_the_mission_changes_nothing() -> None:
    model = world()
    model.on_token("sensor/2", alive=True, wall=0.0)
    assert model.rejoin(0.0) == []
    assert model.faults == []


def test_a_restart_brings_back_a_killed_sensor_whose_token_is_there() -> None:
    model = world()
    model.on_token("sensor/2", alive=True, wall=0.0)
    model.take(Fault(kind="kill", sensors=[2]))
    run_tick(model)  # out; its batch has not taken its token yet
    model.take(Fault(kind="restart", sensors=[2]))
    model.apply_due(0.0)
    assert model.rejoin(0.0) == [2]
    assert ticked(model) == [0, 1, 2, 3]
    assert kinds(model) == [("kill", [2], 0), ("restart", [2], 1), ("back", [2], 1)]


def test_a_token_that_comes_before_its_restarts_tick_waits_for_that_tick() -> None:
    """Its batch restarts it as soon as it hears the fault, ahead of the tick: the world takes
    it back at the restart's tick, so a lockstep mission with restarts is reproducible."""
    model = world()
    model.on_token("sensor/2", alive=True, wall=0.0)
    model.take(Fault(kind="kill", sensors=[2], at_tick=1))
    assert run_tick(model) == [0, 1, 2, 3]
    assert run_tick(model) == [0, 1, 3]
    model.on_token("sensor/2", alive=False, wall=0.0)
    model.take(Fault(kind="restart", sensors=[2], at_tick=4))
    model.on_token("sensor/2", alive=True, wall=0.0)  # restarted at once
    assert run_tick(model) == [0, 1, 3]  # tick 2
    assert run_tick(model) == [0, 1, 3]
    assert run_tick(model) == [0, 1, 2, 3]  # tick 4
    assert ("back", [2], 4) in kinds(model)


def test_a_restart_of_a_sensor_with_no_token_waits_for_its_token() -> None:
    model = world()
    model.on_token("sensor/2", alive=True, wall=0.0)
    model.take(Fault(kind="kill", sensors=[2]))
    model.apply_due(0.0)
    model.on_token("sensor/2", alive=False, wall=0.0)
    model.take(Fault(kind="restart", sensors=[2]))
    model.apply_due(0.0)
    assert model.rejoin(0.0) == []
    assert ticked(model) == [0, 1, 3]
    model.end_tick()
    model.on_token("sensor/2", alive=True, wall=0.0)
    assert model.rejoin(0.0) == [2]
    assert kinds(model) == [
        ("kill", [2], 0),
        ("gone", [2], 0),
        ("restart", [2], 0),
        ("back", [2], 1),
    ]


def test_tokens_that_are_not_of_a_sensor_of_the_mission_leave_the_sensors_alone() -> None:
    model = world()
    for who in ("radio/0", "fusion/0", "host/0-3", "sensor/4", "sensor/x"):
        assert model.on_token(who, alive=True, wall=0.0) is None
        assert model.on_token(who, alive=False, wall=0.0) is None
    assert model.live.all()
    assert model.faults == []


def test_the_mission_waits_for_the_radio_the_fusion_centre_and_every_sensor() -> None:
    model = world()
    needed = ["fusion/0", "radio/0", "sensor/0", "sensor/1", "sensor/2", "sensor/3"]
    assert model.absent() == needed
    model.on_token("host/0-3", alive=True, wall=0.0)
    assert model.absent() == needed
    for who in needed:
        model.on_token(who, alive=True, wall=0.0)
    assert model.absent() == []
    model.on_token("radio/0", alive=False, wall=0.0)
    assert model.absent() == ["radio/0"]


def test_a_fault_that_is_not_the_worlds_is_answered_and_logged_at_its_tick() -> None:
    model = world()
    loss = Fault(kind="loss", loss={"model": "bernoulli", "p": 0.5}, at_tick=3)
    ack = model.take(loss)
    assert ack.taken
    assert "scheduled for tick 3" in ack.detail
    for _ in range(3):
        run_tick(model)
    assert model.apply_due(0.0) == [loss]
    assert model.live.all()
    assert kinds(model) == [("loss", [], 3)]


# -- the bodies: a sensor out of the mission is crash-stopped, a late one holds its control ----

PUSH = np.array([1.0, -0.5])


def push_all(model: WorldModel, but: tuple[int, ...] = ()) -> None:
    """Open the tick and send every sensor that got it (but `but`) the control PUSH."""
    model.apply_due(0.0)
    model.rejoin(0.0)
    for sensor in ticked(model):
        if sensor not in but:
            model.on_control(ControlMsg(sensor, model.tick, {"u": PUSH}))
    model.end_tick()


def test_a_killed_sensor_stops_where_it_was_and_stays_there_to_the_bit() -> None:
    model = world()
    model.take(Fault(kind="kill", sensors=[2], at_tick=3))
    for _ in range(3):
        push_all(model)
    assert np.any(model.p[2] != 0)  # it was moving when it was killed
    stopped = model.q[2].copy()
    for _ in range(10):
        push_all(model)
    assert all(np.array_equal(q[2], stopped) for q in model.trajectory[3:])
    assert np.array_equal(model.p[2], [0.0, 0.0])
    assert np.all(model.p[[0, 1, 3]] != 0)  # the others move on
    alive = np.array(model.alive)
    assert alive[:3].all()
    assert not alive[3:, 2].any()
    assert alive[3:, [0, 1, 3]].all()


def test_a_paused_sensor_holds_still_and_comes_back_from_rest() -> None:
    model = world()
    push_all(model)
    push_all(model)
    model.on_token("sensor/1", alive=False, wall=0.0)  # a pause withdraws the token
    held = model.q[1].copy()
    push_all(model)
    push_all(model)
    assert np.array_equal(model.q[1], held)
    model.on_token("sensor/1", alive=True, wall=0.0)
    model.apply_due(0.0)
    assert model.rejoin(0.0) == [1]
    model.begin_tick()
    model.end_tick()  # back, but no control yet: it starts from rest, and stays
    assert np.array_equal(model.q[1], held)
    push_all(model)
    assert not np.array_equal(model.q[1], held)  # its first control moves it again


def test_a_late_sensor_in_the_mission_keeps_its_last_control_for_the_tick() -> None:
    model = world()
    push_all(model)
    q, p = model.q[3].copy(), model.p[3].copy()
    push_all(model, but=(3,))  # its control of this tick is late
    dt = model.scenario.dt
    assert model.late[3] == 1
    assert np.array_equal(model.q[3], q + p * dt + 0.5 * PUSH * dt * dt)
    assert np.array_equal(model.p[3], p + PUSH * dt)


def test_a_restart_of_sensors_in_the_mission_is_refused_and_not_logged() -> None:
    model = world()
    run_tick(model)
    ack = model.take(Fault(kind="restart", sensors=[1, 2]))
    assert not ack.taken
    assert "sensors 1-2 are in the mission" in ack.detail
    run_tick(model)
    assert model.faults == []
    # one of them killed: the restart takes that one back, and is logged
    model.take(Fault(kind="kill", sensors=[2]))
    run_tick(model)
    ack = model.take(Fault(kind="restart", sensors=[1, 2]))
    assert ack.taken
    assert "takes sensors 2 back" in ack.detail
    run_tick(model)
    assert [k for k, _, _ in kinds(model)] == ["kill", "restart"]


def test_a_restart_after_a_kill_still_pending_is_taken() -> None:
    model = world()
    model.take(Fault(kind="kill", sensors=[3], at_tick=5))
    assert model.take(Fault(kind="restart", sensors=[3], at_tick=8)).taken
