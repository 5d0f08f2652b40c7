"""Missions on this machine's cores: worker processes that each run one mission at a time.

Each worker is a spawned process (`cli.sweep.worker`) with a pipe of its own, and the parent
hands it the next mission when it answers, so the parent always knows which mission each
worker runs. A worker that dies (killed, out of memory, a user filter that ends the process)
is that mission's failure, an Outcome with its error, and a fresh worker takes its place: the
sweep goes on. Closing the generator (done, or interrupted) ends every worker.
"""

from __future__ import annotations

import contextlib
import multiprocessing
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
        pool = [self._start() for _ in range(min(self.workers, len(todo)))]
        try:
            for worker in pool:
                self._hand(worker, todo)
            while busy := [w for w in pool if w.mission is not None]:
                ready: set[object] = set(
                    wait([o for w in busy for o in (w.conn, w.process.sentinel)])
                )
                for worker in busy:
                    outcome = self._answer(worker, ready)
                    if outcome is not None:
                        yield outcome
                        self._hand(worker, todo)
                    elif worker.process.sentinel in ready or worker.conn in ready:
                        died = self._died(worker)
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
        worker.mission = todo.popleft() if todo else None
        with contextlib.suppress(OSError):  # it died meanwhile: its sentinel says so next
            worker.conn.send(worker.mission)

    @staticmethod
    def _answer(worker: _Worker, ready: set[object]) -> Outcome | None:
        """The outcome `worker` sent, if it sent one."""
        if worker.mission is None or worker.conn not in ready:
            return None
        try:
            outcome: Outcome = worker.conn.recv()
        except (EOFError, OSError):  # it died before it answered
            return None
        worker.mission = None
        return outcome

    @staticmethod
    def _died(worker: _Worker) -> Outcome | None:
        """The failure of the mission a dead `worker` was running (None if it ran none)."""
        worker.process.join(END_GRACE_S)
        mission, worker.mission = worker.mission, None
        if mission is None:
            return None
        code = worker.process.exitcode
        return failed(mission, 0.0, f"its worker process died (exit code {code})")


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


def in_process(missions: Sequence[Mission]) -> Generator[Outcome, None, None]:
    """The missions one after another in this very process (for a library caller or a test
    that wants no processes; a mission that ends the process ends this one)."""
    for mission in missions:
        yield run_mission(mission)
