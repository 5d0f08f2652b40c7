"""Missions on this machine's cores: worker processes that each run one mission at a time.

Each worker is a spawned process (`cli.sweep.worker`) with a pipe of its own; the parent
hands it a mission, the worker says it has started it, then sends its outcome and gets the
next. So the parent always knows which mission each worker runs: a worker that dies (killed,
out of memory, a user filter that ends the process) while it runs a mission is that mission's
failure, an Outcome with its error, and one that dies before it started its mission gives the
mission back to be run by another. A fresh worker takes the dead one's place: the sweep goes
on. Closing the generator (done, or interrupted) ends every worker.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from collections import deque
from collections.abc import Generator, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from multiprocessing.process import BaseProcess

from coopsense.cli.sweep.grid import Mission
from coopsense.cli.sweep.mission import Outcome, failed, run_mission
from coopsense.cli.sweep.worker import worker_main

END_GRACE_S = 5.0  # seconds a worker is given to end on SIGTERM before SIGKILL


@dataclass
class _Worker:
    process: BaseProcess
    conn: Connection
    mission: Mission | None = None
    started: bool = False  # the worker said it started `mission`
    gone: bool = False  # its pipe closed: it died


class LocalPool:
    """`workers` processes on this machine; call it with missions for their outcomes, in the
    order they finish."""

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ValueError(f"a pool needs a worker, not {workers}")
        self.workers = workers
        self._context = multiprocessing.get_context("spawn")

    def __call__(self, missions: Sequence[Mission]) -> Generator[Outcome, None, None]:
        todo = deque(missions)
        given_back: set[int] = set()  # missions a worker died before starting, once each
        pool = [self._start() for _ in range(min(self.workers, len(todo)))]
        try:
            for worker in pool:
                self._hand(worker, todo)
            while busy := [w for w in pool if w.mission is not None]:
                ready: set[object] = set(
                    wait([o for w in busy for o in (w.conn, w.process.sentinel)])
                )
                for worker in busy:
                    outcome = self._read(worker) if worker.conn in ready else None
                    if outcome is not None:
                        yield outcome
                        self._hand(worker, todo)
                    elif worker.gone or worker.process.sentinel in ready:
                        died = self._died(worker, todo, given_back)
                        if died is not None:
                            yield died
                        _end(worker)
                        pool.remove(worker)
                        if todo:
                            pool.append(self._start())
                            self._hand(pool[-1], todo)
        finally:
            for worker in pool:
                _end(worker)

    def _start(self) -> _Worker:
        parent, child = self._context.Pipe()
        process = self._context.Process(target=worker_main, args=(child,), daemon=True)
        process.start()
        child.close()
        return _Worker(process, parent)

    @staticmethod
    def _hand(worker: _Worker, todo: deque[Mission]) -> None:
        """Give `worker` the next mission, or tell it to end."""
        worker.mission, worker.started = (todo.popleft() if todo else None), False
        with contextlib.suppress(OSError):  # it died meanwhile: its sentinel says so next
            worker.conn.send(worker.mission)

    @staticmethod
    def _read(worker: _Worker) -> Outcome | None:
        """What `worker` sent: that it started its mission, and its outcome if it sent one."""
        try:
            while worker.conn.poll():
                message = worker.conn.recv()
                if isinstance(message, Outcome):
                    worker.mission = None
                    return message
                worker.started = True
        except (EOFError, OSError):  # it died: its pipe closed
            worker.gone = True
        return None

    @staticmethod
    def _died(worker: _Worker, todo: deque[Mission], given_back: set[int]) -> Outcome | None:
        """The failure of the mission a dead `worker` was running; None if it ran none, or had
        not started it (then the mission goes back to be run first, once)."""
        worker.process.join(END_GRACE_S)
        mission, worker.mission = worker.mission, None
        if mission is None:
            return None
        code = worker.process.exitcode
        if not worker.started and mission.index not in given_back:
            given_back.add(mission.index)
            todo.appendleft(mission)
            return None
        when = "" if worker.started else " before it started"
        return failed(mission, 0.0, f"its worker process died{when} (exit code {code})")


def _end(worker: _Worker) -> None:
    if worker.process.is_alive() and worker.mission is None:
        with contextlib.suppress(OSError):  # it ended already
            worker.conn.send(None)
        worker.process.join(END_GRACE_S)
    if worker.process.is_alive():
        worker.process.terminate()
        worker.process.join(END_GRACE_S)
    if worker.process.is_alive():
        worker.process.kill()
        worker.process.join()
    worker.conn.close()


def cores() -> int:
    """The cores this process may run on (fewer than the machine's in a container): the
    default number of workers."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def in_process(missions: Sequence[Mission]) -> Generator[Outcome, None, None]:
    """The missions one after another in this very process (for a library caller or a test
    that wants no processes; a mission that ends the process ends this one)."""
    for mission in missions:
        yield run_mission(mission)
