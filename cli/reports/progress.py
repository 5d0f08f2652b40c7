"""A progress report driven as a `progress(done, total)` callback, as the simulations call it.

It writes to stderr, so a command's stdout (a table, or JSON for a pipe) stays clean. On a
terminal it is a bar, and transient: once the work is done the bar is wiped rather than left
in the log. Not on a terminal (a pipe, a CI log) it writes a line every `LINE_EVERY` of the
work instead, as pip and tqdm do, so a long run shows it is alive. Quiet, it writes nothing at
all, and the callback costs one call.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Self

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

ProgressCallback = Callable[[int, int], None]
LINE_EVERY = 0.05  # not on a terminal: a line each time this share more of the work is done


class ProgressBar:
    """Use as a context manager; the object itself is the callback.

    >>> with ProgressBar("reference run", quiet=True) as progress:
    ...     progress(1, 10)
    """

    def __init__(
        self,
        description: str,
        *,
        quiet: bool = False,
        console: Console | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.description = description
        self.quiet = quiet
        self.done = 0
        self.total = 0
        # Built here, not at import, so it writes to whatever sys.stderr is by then.
        shown = console if console is not None else Console(stderr=True)
        self._lines: LineReport | None = None
        self._progress: Progress | None = None
        self._task: TaskID | None = None
        if not quiet and not shown.is_terminal:
            self._lines = LineReport(description, shown, clock)
        elif not quiet:
            self._progress = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                console=shown,
                transient=True,
            )

    def __enter__(self) -> Self:
        if self._progress is not None:
            self._progress.start()
        return self

    def __exit__(self, *_: object) -> None:
        if self._progress is not None:
            self._progress.stop()

    def __call__(self, done: int, total: int) -> None:
        """Report that `done` of `total` steps are finished."""
        self.done, self.total = done, total
        if self._lines is not None:
            self._lines.update(done, total)
        if self._progress is None:
            return
        if self._task is None:
            self._task = self._progress.add_task(self.description, total=total)
        self._progress.update(self._task, completed=done, total=total)


class LineReport:
    """Progress as plain lines: one each time another `LINE_EVERY` of the work is done, with
    the elapsed time and, from the pace so far, the time left."""

    def __init__(self, description: str, console: Console, clock: Callable[[], float]) -> None:
        self.description = description
        self.console = console
        self.clock = clock
        self.started = clock()
        self.said = -1  # the last step (in LINE_EVERY) written

    def update(self, done: int, total: int) -> None:
        if total <= 0:
            return
        step = int(done / total / LINE_EVERY + 1e-9)
        if step <= self.said:
            return
        self.said = step
        elapsed = self.clock() - self.started
        left = elapsed * (total - done) / done if done > 0 else None
        eta = f", about {left:.0f} s left" if left is not None and done < total else ""
        self.console.print(
            f"{self.description}: {done / total:4.0%} ({done}/{total}), {elapsed:.0f} s{eta}",
            highlight=False,
            soft_wrap=True,
        )
