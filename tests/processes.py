"""Our CLI as real processes, for the tests that run parts by hand."""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest


def spawn(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    """`python -m cli ARGS` with its output (both streams) in `log`."""
    with log.open("wb") as out:
        return subprocess.Popen(
            [sys.executable, "-m", "cli", *args],
            stdout=out,
            stderr=subprocess.STDOUT,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )


def log_line(path: Path, text: str, timeout: float) -> str:
    """The first line of a process's log that holds `text`, once it is written."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for line in path.read_text().splitlines():
            if text in line:
                return line
        time.sleep(0.2)
    pytest.fail(f"no {text!r} in {path} within {timeout} s:\n{path.read_text()}")
