"""`coopsense reliability --nemesis`: a real-time mission under the nemesis, judged at its end
(cli/reliability/run_nemesis.py); bad options refused; its row added to the report."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from coopsense.cli.app import app
from coopsense.cli.reliability.check import Check
from coopsense.cli.reliability.checks import append_row, report, write_report
from coopsense.cli.reliability.run_nemesis import nemesis_plan, run_nemesis

# 3 minutes of faults (the issue's), then the final heal, 2 s to rejoin and 10 s of quiet ticks:
# about 3.5 minutes of wall time with the start and the collection; seed 1 draws 68 faults of
# every kind (11 kills and their restarts, 4 pauses, 15 loss and 12 latency settings, 7
# partitions and 8 heals). The 30-minute soak is run by hand (docs/RELIABILITY.md).
SECONDS = 180.0
SEED = 1


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_three_minutes_of_random_faults_leave_no_nan_no_stray_death_exact_books_good_maps() -> None:
    run = run_nemesis(SECONDS, SEED)
    said = "; ".join(f"{v.name}: {v.measured}" for v in run.verdicts) + run.error
    assert run.happened, f"not every planned fault was logged: {run.history}"
    kinds = {h["kind"] for h in run.history}
    assert {"kill", "restart", "pause", "loss", "latency", "partition", "gone", "back"} <= kinds
    assert run.verdicts, said
    for v in run.verdicts:
        assert v.passed is True, f"{v.name}: {v.measured} ({said})"
    assert run.passed


def test_the_plan_the_command_runs_is_seeded_and_ends_in_a_final_heal() -> None:
    a, b = nemesis_plan(60, 4), nemesis_plan(60, 4)
    assert a.faults == b.faults
    assert a.heal_tick == 240
    assert a.ticks == 240 + 8 + 40
    assert [f.kind for f in a.faults if f.at_tick == a.heal_tick][:3] == [
        "heal",
        "loss",
        "latency",
    ]


@pytest.mark.parametrize(
    ("args", "option"),
    [
        (["--nemesis", "-5"], "--nemesis"),
        (["--nemesis", "0"], "--nemesis"),
        (["--nemesis", "nan"], "--nemesis"),
        (["--nemesis", "10", "--seed", "-1"], "--seed"),
        (["--nemesis", "10", "--only", "kill"], "--only"),
        (["--report"], "--report"),
        (["--signals"], "--signals"),
        (["--runs", "0"], "--runs 0"),
        (["--runs", "1001"], "--runs 1001"),
        (["--nemesis", "10", "--runs", "2"], "--runs 2"),
    ],
)
def test_bad_nemesis_options_exit_2_naming_the_option(args: list[str], option: str) -> None:
    result = CliRunner().invoke(app, ["reliability", *args])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"coopsense: {option}")


def row(name: str) -> Check:
    check = Check(name, "injected | piped", "criterion", {"measured": 1})
    check.happened = check.held = True
    return check


def test_a_nemesis_row_goes_after_the_tables_last_row_and_keeps_the_rest(tmp_path: Path) -> None:
    out = tmp_path / "RELIABILITY.md"
    out.write_text(report([row("kill"), row("pause")]) + "\nA note after the table.\n")
    append_row(out, row("nemesis, 60 s, seed 1"))
    lines = out.read_text().splitlines()
    table = [k for k, line in enumerate(lines) if line.startswith("|")]
    assert lines[table[-1]].startswith("| nemesis, 60 s, seed 1 | injected \\| piped |")
    assert lines[table[-1]].endswith("| pass |")
    assert lines[-1] == "A note after the table."
    assert table == list(range(table[0], table[0] + 5))  # header, rule, 2 rows, the new one


def test_a_nemesis_row_starts_a_report_where_there_is_none(tmp_path: Path) -> None:
    out = tmp_path / "docs" / "RELIABILITY.md"
    append_row(out, row("nemesis, 60 s, seed 1"))
    assert out.read_text() == report([row("nemesis, 60 s, seed 1")])


def test_rewriting_the_report_keeps_its_nemesis_rows(tmp_path: Path) -> None:
    out = tmp_path / "RELIABILITY.md"
    append_row(out, row("nemesis, 60 s, seed 1"))
    write_report([], out)
    assert out.read_text() == report([row("nemesis, 60 s, seed 1")])
