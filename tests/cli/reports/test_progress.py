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
