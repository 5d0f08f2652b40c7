"""The progress bar the simulations drive."""

from __future__ import annotations

import io

from rich.console import Console

from coopsense.cli.reports.progress import ProgressBar


def test_progress_bar_quiet_draws_nothing_but_counts() -> None:
    buffer = io.StringIO()
    with ProgressBar("work", quiet=True, console=Console(file=buffer)) as bar:
        bar(3, 10)
    assert (bar.done, bar.total) == (3, 10)
    assert buffer.getvalue() == ""


def test_progress_bar_draws_on_its_console() -> None:
    buffer = io.StringIO()
    console = Console(file=buffer, force_terminal=True, width=80)
    with ProgressBar("work", console=console) as bar:
        bar(5, 10)
        bar(10, 10)
    assert "work" in buffer.getvalue()
    assert (bar.done, bar.total) == (10, 10)


class Clock:
    """A simulated clock, moved by the test."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_not_on_a_terminal_it_writes_a_line_every_five_percent_with_the_time_left() -> None:
    buffer, clock = io.StringIO(), Clock()
    console = Console(file=buffer, force_terminal=False, width=200)
    with ProgressBar("reference run", console=console, clock=clock) as bar:
        for done in range(1, 201):
            clock.now += 2.0
            bar(done, 200)
    lines = buffer.getvalue().splitlines()
    assert len(lines) == 21  # at the start, then 5%, 10%, ... 100%: none twice, none missed
    assert lines[0] == "reference run:   0% (1/200), 2 s, about 398 s left"
    assert lines[1] == "reference run:   5% (10/200), 20 s, about 380 s left"
    assert lines[-1] == "reference run: 100% (200/200), 400 s"
    assert "\x1b" not in buffer.getvalue()  # plain text for a log


def test_not_on_a_terminal_a_jump_writes_one_line_not_one_per_step_skipped() -> None:
    buffer = io.StringIO()
    console = Console(file=buffer, force_terminal=False, width=200)
    with ProgressBar("work", console=console, clock=Clock()) as bar:
        bar(0, 10)
        bar(7, 10)
    assert [
        line.split(":")[1].split("(")[0].strip() for line in buffer.getvalue().splitlines()
    ] == [
        "0%",
        "70%",
    ]
