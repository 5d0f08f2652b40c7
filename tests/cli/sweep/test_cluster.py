"""Missions on a Dask cluster: Dask's own LocalCluster (a real scheduler and two worker
processes on loopback) gives the very tables this machine's workers give."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import pytest

from coopsense.cli.reports.sweep import write_outputs
from coopsense.cli.sweep.cluster import DaskCluster
from coopsense.cli.sweep.driver import run_sweep
from coopsense.cli.sweep.grid import SweepError
from coopsense.cli.sweep.local import LocalPool
from coopsense.cli.sweep.store import SUMMARY, TABLE
from coopsense.protocol.bus import free_tcp_endpoint
from coopsense.protocol.scenario import FILTERS
from tests.cli.sweep.conftest import tiny_plan


def rows(path: Path, *, but: str | None = None) -> list[dict[str, str]]:
    read = csv.DictReader(io.StringIO(path.read_text(encoding="utf-8")))
    return [{k: v for k, v in row.items() if k != but} for row in read]


@pytest.mark.slow
def test_a_cluster_sweep_gives_the_local_tables_to_the_bit(tmp_path: Path) -> None:
    """Costs about 6 s on an idle machine, 12 s at load 8: a LocalCluster of two workers and
    two local workers started, 4 tiny missions with every filter each way."""
    from distributed import LocalCluster  # here: the fast tests need not import it

    plan = tiny_plan("radio.loss=0,0.3", seeds=2, filters=FILTERS)
    local = run_sweep(plan, tmp_path / "local", LocalPool(2))
    with (
        LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        DaskCluster(cluster.scheduler_address) as dask,
    ):
        workers = dask.client.scheduler_info()["workers"]
        assert len(workers) == 2
        remote = run_sweep(plan, tmp_path / "cluster", dask)
    for run, where in ((local, "local"), (remote, "cluster")):
        assert run.left == 0
        assert run.failed == []
        write_outputs(tmp_path / where, run, figures=False)
    ours = rows(tmp_path / "local" / TABLE, but="seconds")
    theirs = rows(tmp_path / "cluster" / TABLE, but="seconds")
    assert len(ours) == 4 * 8  # 4 missions, 7 maps and the centre's
    assert ours == theirs
    assert rows(tmp_path / "local" / SUMMARY) == rows(tmp_path / "cluster" / SUMMARY)
    # the table is not one row repeated: the seeds and the losses drive the missions
    assert len({r["rmse"] for r in ours if r["map"] == "stream"}) == 4


@pytest.mark.slow
def test_a_scheduler_that_is_not_there_is_one_line() -> None:
    """Costs about 1 s: the connection's timeout."""
    address = free_tcp_endpoint().replace("tcp/", "tcp://")
    with pytest.raises(SweepError) as caught:
        DaskCluster(address, timeout=1.0)
    message = str(caught.value)
    assert message.startswith(f"--scheduler {address}: cannot reach the scheduler: ")
    assert "\n" not in message
