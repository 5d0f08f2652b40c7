"""A sweep from plan to journal: interrupted it keeps what finished, --resume runs the rest."""

from __future__ import annotations

import csv
import io
from collections.abc import Generator, Sequence
from pathlib import Path

import pytest

from coopsense.cli.sweep.driver import SweepRun, run_sweep
from coopsense.cli.sweep.grid import Mission, SweepError
from coopsense.cli.sweep.local import in_process
from coopsense.cli.sweep.mission import Outcome, failed
from coopsense.cli.sweep.table import SECONDS, csv_text, tidy_columns, tidy_rows
from tests.cli.sweep.conftest import tiny_plan

PLAN = tiny_plan("radio.loss=0,0.3", seeds=2)  # 4 missions


class Asked:
    """An executor that runs missions here and records which it was asked for; with
    `interrupt_after`, Ctrl-C arrives once it gave that many."""

    def __init__(self, interrupt_after: int | None = None) -> None:
        self.asked: list[int] = []
        self.interrupt_after = interrupt_after

    def __call__(self, missions: Sequence[Mission]) -> Generator[Outcome, None, None]:
        self.asked += [m.index for m in missions]
        for given, outcome in enumerate(in_process(missions)):
            if given == self.interrupt_after:
                raise KeyboardInterrupt
            yield outcome


def table(run: SweepRun) -> list[dict[str, str]]:
    """The tidy table as CSV read back, without the wall seconds."""
    text = csv_text(tidy_columns(run.plan), tidy_rows(run.missions, run.outcomes))
    return [
        {k: v for k, v in row.items() if k != SECONDS} for row in csv.DictReader(io.StringIO(text))
    ]


def test_an_interrupted_sweep_keeps_what_finished_and_resume_runs_the_rest(
    tmp_path: Path,
) -> None:
    whole = run_sweep(PLAN, tmp_path / "whole", Asked())
    assert not whole.interrupted
    assert whole.left == 0
    assert whole.ran == 4

    cut = Asked(interrupt_after=2)
    seen: list[tuple[int, int]] = []
    first = run_sweep(PLAN, tmp_path / "cut", cut, progress=lambda d, t: seen.append((d, t)))
    assert first.interrupted
    assert sorted(first.outcomes) == [0, 1]
    assert seen == [(0, 4), (1, 4), (2, 4)]

    rest = Asked()
    again = run_sweep(PLAN, tmp_path / "cut", rest, resume=True)
    assert rest.asked == [2, 3]
    assert not again.interrupted
    assert again.left == 0
    assert again.ran == 2
    assert table(again) == table(whole)
    assert len(table(whole)) == 4 * 2  # a row per mission and map (stream, centralized)


def test_resume_runs_a_failed_mission_again(tmp_path: Path) -> None:
    class FailsOne(Asked):
        def __call__(self, missions: Sequence[Mission]) -> Generator[Outcome, None, None]:
            for outcome in super().__call__(missions):
                if outcome.mission == 1:
                    yield failed(missions[1], 0.0, "its worker process died (exit code -9)")
                else:
                    yield outcome

    first = run_sweep(PLAN, tmp_path, FailsOne())
    assert [o.mission for o in first.failed] == [1]
    rest = Asked()
    again = run_sweep(PLAN, tmp_path, rest, resume=True)
    assert rest.asked == [1]
    assert again.failed == []


def test_a_folder_holding_a_sweep_is_not_overwritten(tmp_path: Path) -> None:
    run_sweep(PLAN, tmp_path, Asked(interrupt_after=1))
    with pytest.raises(SweepError, match="holds a sweep already \\(1 missions finished\\)"):
        run_sweep(PLAN, tmp_path, Asked())
    other = tiny_plan("radio.loss=0,0.3", seeds=3)
    with pytest.raises(SweepError, match="holds another sweep \\(its seeds differ\\)"):
        run_sweep(other, tmp_path, Asked(), resume=True)
    with pytest.raises(SweepError, match="holds no sweep"):
        run_sweep(PLAN, tmp_path / "empty", Asked(), resume=True)
