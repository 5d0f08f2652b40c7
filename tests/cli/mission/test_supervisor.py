"""Workers under supervision: the restart intensity on a simulated clock, and a sensor batch
killed with SIGKILL mid-mission that `run_emulated` starts again."""

import asyncio
import os
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from coopsense.cli.mission.orchestrate import run_emulated
from coopsense.cli.mission.supervisor import (
    MissionFailedError,
    RestartIntensity,
    Supervisor,
    exit_code,
    tail,
)
from coopsense.protocol.bus import Bus, BusConfig
from coopsense.protocol.keys import Keys
from coopsense.protocol.scenario import Scenario
from tests.processes import world_at


def test_at_most_max_restarts_in_any_period() -> None:
    rule = RestartIntensity(max_restarts=2, period=10.0)
    assert [rule.allow(t) for t in (0.0, 1.0, 2.0, 10.5, 11.0, 11.5, 25.0)] == [
        True,  # 1 in (-10, 0]
        True,  # 2
        False,  # a third within 10 s of the first
        True,  # the one at 0 has left the window
        True,  # 1.0 has left it too: 10.5 and 11.0 are in it
        False,
        True,
    ]


def batch_pid(swarm: str, ids: str) -> int | None:
    found = subprocess.run(
        ["pgrep", "-f", "--", f"-m coopsense agents --ids {ids} .*--swarm {swarm}"],
        capture_output=True,
        text=True,
        check=False,
    ).stdout.split()
    return int(found[0]) if found else None


async def kill_batch(endpoint: str, swarm: str, ids: str, times: int) -> None:
    """Once the mission is under way (tick 30, checkpoints written), SIGKILL the batch
    running `ids`, `times` times (each time the process started anew)."""
    async with await Bus.open(BusConfig(mode="client", connect=[endpoint])) as bus:
        states = bus.subscribe(Keys(swarm).world_state)
        await world_at(states, 30)
        killed: set[int] = set()
        while len(killed) < times:
            pid = batch_pid(swarm, ids)
            if pid is not None and pid not in killed:
                os.kill(pid, signal.SIGKILL)
                killed.add(pid)
            await asyncio.sleep(0.1)


def mission() -> Scenario:
    return Scenario.model_validate(
        {"seed": 8, "ticks": 400, "sensors": {"count": 4}, "emulator": {"checkpoint_every": 10}}
    )


@pytest.mark.slow
def test_a_batch_killed_mid_mission_is_started_again_and_its_sensors_rejoin() -> None:
    async def killing(endpoint: str, _: object) -> None:
        await kill_batch(endpoint, "sup-one", "2-3", 1)

    run = run_emulated(mission(), procs=2, swarm="sup-one", during=killing)
    result = asyncio.run(asyncio.wait_for(run, 180))
    assert result.restarts == {"sensors-1": 1}
    assert result.alive_at_end == [0, 1, 2, 3]  # back, and there at the end
    kinds = [(f["kind"], f["sensors"]) for f in result.faults]
    assert ("gone", [2]) in kinds
    assert ("back", [2]) in kinds
    assert result.sensor_counts[2]["incarnation"] > 0  # a new incarnation


@pytest.mark.slow
def test_a_batch_that_keeps_dying_fails_the_mission_naming_it() -> None:
    async def killing(endpoint: str, _: object) -> None:
        await kill_batch(endpoint, "sup-two", "2-3", 2)

    run = run_emulated(
        mission(), procs=2, swarm="sup-two", during=killing, intensity=RestartIntensity(1, 60.0)
    )
    said = r"sensors-1 exited with code -9 \(SIGKILL\) after 1 restarts within 60 s: giving up"
    with pytest.raises(MissionFailedError, match=said):
        asyncio.run(asyncio.wait_for(run, 180))


def exits(code: int, said: str, log: Path) -> Callable[[str], subprocess.Popen[bytes]]:
    """A `start` whose worker writes `said` on stderr (into `log`) and exits with `code`."""

    def start(_: str) -> subprocess.Popen[bytes]:
        with log.open("ab") as out:
            script = f"import os, sys; print({said!r}, file=sys.stderr); sys.stdout.flush()"
            script += f"; os.kill(os.getpid(), {-code})" if code < 0 else f"; sys.exit({code})"
            return subprocess.Popen([sys.executable, "-c", script], stdout=out, stderr=out)

    return start


def test_a_worker_that_fails_is_said_with_its_exit_code_signal_and_last_lines(
    tmp_path: Path,
) -> None:
    log = tmp_path / "world.log"
    log.write_text("".join(f"line {k}\n" for k in range(30)))  # what it wrote before
    supervisor = Supervisor(
        exits(-6, "panicked: the end", log),
        lambda _: False,
        last_words=lambda _: tail(log.read_text()),
    )
    supervisor.add("world")
    supervisor.workers["world"].wait(timeout=30)
    with pytest.raises(MissionFailedError) as failure:
        supervisor.check()
    said = str(failure.value).splitlines()
    assert said[0] == "world exited early with code -6 (SIGABRT); the end of its output:"
    assert said[1:] == [f"    line {k}" for k in range(11, 30)] + ["    panicked: the end"]
    at_end = supervisor.failures({"world": -6, "sensors-0": 0, "radio": None})  # bad ones only
    assert at_end == str(failure.value).replace("exited early", "exited")
    assert supervisor.failures({"world": 0}) == ""


def test_an_exit_code_names_the_signal_that_ended_the_process() -> None:
    assert exit_code(0) == "code 0"
    assert exit_code(1) == "code 1"
    assert exit_code(-9) == "code -9 (SIGKILL)"
    assert exit_code(-6) == "code -6 (SIGABRT)"
    assert exit_code(-200) == "code -200"  # no such signal
