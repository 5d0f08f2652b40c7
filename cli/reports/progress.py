"""A progress bar driven as a `progress(done, total)` callback, as the simulations call it.

It draws on stderr, so a command's stdout (a table, or JSON for a pipe) stays clean, and it
is transient: once the work is done the bar is wiped rather than left in the log. Quiet, it
draws nothing at all, and the callback costs one call.
"""

from __future__ import annotations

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


class ProgressBar:
    """Use as a context manager; the object itself is the callback.

    >>> with ProgressBar("reference run", quiet=True) as progress:
    ...     progress(1, 10)
    """

    def __init__(
        self, description: str, *, quiet: bool = False, console: Console | None = None
    ) -> None:
        self.description = description
        self.quiet = quiet
        self.done = 0
        self.total = 0
        self._progress: Progress | None = None
        self._task: TaskID | None = None
        if not quiet:
            self._progress = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                # Built here, not at import, so it writes to whatever sys.stderr is by then.
                console=console if console is not None else Console(stderr=True),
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
        if self._progress is None:
            return
        if self._task is None:
            self._task = self._progress.add_task(self.description, total=total)
        self._progress.update(self._task, completed=done, total=total)
