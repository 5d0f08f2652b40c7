"""A sweep's folder: the journal keeps what finished, and a line cut by a crash is dropped."""

from __future__ import annotations

from pathlib import Path

from coopsense.cli.sweep.mission import Outcome
from coopsense.cli.sweep.store import JOURNAL, SweepFolder


def outcome(k: int, error: str | None = None) -> Outcome:
    return Outcome(k, 0.25, {"stream": {"rmse": k / 7}}, {"min_distance": 0.3}, error)


def test_the_journal_gives_back_what_was_appended(tmp_path: Path) -> None:
    store = SweepFolder(tmp_path)
    assert store.outcomes() == {}
    for k in range(3):
        store.append(outcome(k))
    assert store.outcomes() == {k: outcome(k) for k in range(3)}


def test_a_later_line_for_a_mission_wins(tmp_path: Path) -> None:
    store = SweepFolder(tmp_path)
    store.append(outcome(1, error="died"))
    store.append(outcome(1))
    assert store.outcomes() == {1: outcome(1)}


def test_a_line_cut_short_is_dropped_and_the_journal_mended(tmp_path: Path) -> None:
    store = SweepFolder(tmp_path)
    store.append(outcome(0))
    store.append(outcome(1))
    journal = tmp_path / JOURNAL
    text = journal.read_text(encoding="utf-8")
    journal.write_text(text[:-20], encoding="utf-8")  # the second line, cut by a crash
    assert store.outcomes() == {0: outcome(0)}
    store.append(outcome(2))
    assert store.outcomes() == {0: outcome(0), 2: outcome(2)}


def test_a_plan_is_stored(tmp_path: Path) -> None:
    store = SweepFolder(tmp_path)
    assert store.plan() is None
    store.write_plan({"seeds": [0, 1]})
    assert store.plan() == {"seeds": [0, 1]}
