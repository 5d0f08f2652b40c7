"""Missions on a Dask cluster (`coopsense sweep --scheduler ADDRESS`).

Dask's distributed scheduler rather than Ray: it is pure Python (about 5 MB of wheels with its
dependencies against Ray's 80 MB binary), installs with pip on any Python 3.11, starts a
local cluster of two workers in about two seconds, and its workers are plain processes that
import the installed coopsense, as ours do. It is an extra (`pip install 'coopsense[cluster]'`).

Every worker must run the same coopsense (its version is checked before anything runs) and
reach the files the scenario names (a user filter's `path.py`). A mission is submitted as the
picklable `Mission`; its `run_mission` catches what the mission raises, so a task fails only
when its worker dies (Dask runs it again elsewhere, up to its `allowed-failures`), and then it
is that mission's row with the error. The missions of one sweep run where the scheduler puts
them and give the same outcomes to the bit as on this machine: the arithmetic is the same, one
thread per worker process (Dask's nanny pins it as `cli.sweep.worker` does).
"""

from __future__ import annotations

import importlib.metadata
import uuid
from collections.abc import Generator, Sequence
from types import TracebackType
from typing import Any, Self

from coopsense.cli.sweep.grid import Mission, SweepError
from coopsense.cli.sweep.mission import Outcome, failed, run_mission, said

CONNECT_TIMEOUT_S = 10.0  # to reach the scheduler, and for a first worker to be there


def coopsense_version() -> str:
    """This coopsense's version (on a worker, the worker's)."""
    return importlib.metadata.version("coopsense")


class DaskCluster:
    """A connection to the Dask scheduler at `address`; call it with missions for their
    outcomes as they finish. Use as a context manager (it closes the connection)."""

    def __init__(self, address: str, *, timeout: float = CONNECT_TIMEOUT_S) -> None:
        self.address = address
        origin = f"--scheduler {address}"
        try:
            import distributed  # noqa: PLC0415 - an optional extra, loaded when asked for
        except ImportError:
            raise SweepError(
                f"{origin}: Dask's distributed is not installed here "
                "(pip install 'coopsense[cluster]')"
            ) from None
        self._distributed = distributed
        try:
            self.client = distributed.Client(address, timeout=timeout, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as err:
            raise SweepError(f"{origin}: cannot reach the scheduler: {said(err)}") from None
        try:
            self._check_workers(origin, timeout)
        except SweepError:
            self.client.close()
            raise

    def _check_workers(self, origin: str, timeout: float) -> None:
        try:
            self.client.wait_for_workers(1, timeout=timeout)
        except (OSError, TimeoutError) as err:
            raise SweepError(f"{origin}: no worker joined the scheduler ({said(err)})") from None
        ours = coopsense_version()
        try:
            theirs: dict[str, str] = self.client.run(coopsense_version)
        except Exception as err:  # noqa: BLE001 - whatever a worker says, it cannot run ours
            raise SweepError(f"{origin}: the workers cannot run coopsense: {said(err)}") from None
        other = {worker: v for worker, v in theirs.items() if v != ours}
        if other:
            worker, version = next(iter(other.items()))
            raise SweepError(
                f"{origin}: worker {worker} runs coopsense {version}, this is {ours} "
                f"({len(other)} of {len(theirs)} workers differ)"
            )

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.client.close()

    def __call__(self, missions: Sequence[Mission]) -> Generator[Outcome, None, None]:
        token = uuid.uuid4().hex[:8]
        futures: dict[Any, Mission] = {
            self.client.submit(run_mission, m, key=f"coopsense-mission-{m.index}-{token}"): m
            for m in missions
        }
        try:
            for future in self._distributed.as_completed(futures, loop=self.client.loop):
                mission = futures[future]
                if future.status == "finished":
                    yield future.result()
                elif future.status == "error":
                    yield failed(mission, 0.0, f"on the cluster: {said(future.exception())}")
                else:
                    yield failed(mission, 0.0, f"on the cluster: the task was {future.status}")
        finally:
            self.client.cancel([f for f in futures if not f.done()])
