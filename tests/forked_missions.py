"""Tiny missions, several at a time, each part a real process that ends as a part ends (the
interpreter exits and finalizes), made cheaply: forked from this one, which imported the code
once, rather than a fresh interpreter each (whose imports cost a second and a half of CPU).

    python -m tests.forked_missions ENDPOINT SCENARIO FOLDER COUNT AT_ONCE

Each mission, on a swarm of its own: the follower (`coopsense.cli.reliability.netns follow`,
which sends the Stop at the mission's end) is forked and waited for until subscribed, then
`coopsense world` and `coopsense agents --ids 0-1`, all on the router at ENDPOINT. At most
AT_ONCE missions run at a time. Each process's exit code is printed as it ends, one JSON line
(`{"mission": k, "part": "world", "code": 0}`; a signal as minus its number, as subprocess
says it). Nothing here opens a zenoh session: the children are forked before any runtime of
zenoh exists in this process.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # no thread pool to fork with

from coopsense.cli import app as cli  # after the environment it reads
from coopsense.cli.reliability import netns

for name in ("world", "agents"):  # the command modules, which the CLI imports on first use
    cli.load_command(name)

_READY_SECONDS = 30.0


def forked(run: list[str], *, follower: bool = False) -> int:
    """A child running `run` (our CLI's arguments, or the follower's) that ends as the
    command ends: its SystemExit goes up to the top, then the interpreter exits."""
    pid = os.fork()
    if pid == 0:
        sys.exit(netns.main(run) if follower else cli.app(run))
    return pid


def start(endpoint: str, scenario: str, folder: Path, k: int) -> dict[int, str]:
    """Mission k's three processes, by pid."""
    common = ["-e", endpoint, "--scenario", scenario, "--swarm", f"exits-{k}"]
    ready, out = folder / f"{k}.ready", folder / f"{k}.json"
    follow = ["follow", *common, "--ready", str(ready), "--out", str(out)]
    parts = {forked(follow, follower=True): "follower"}
    deadline = time.monotonic() + _READY_SECONDS
    while not ready.exists() and time.monotonic() < deadline:
        time.sleep(0.01)
    parts[forked(["world", *common])] = "world"
    parts[forked(["agents", "--ids", "0-1", *common])] = "sensors"
    return parts


def main(endpoint: str, scenario: str, folder: str, count: str, at_once: str) -> None:
    running: dict[int, tuple[int, str]] = {}  # pid -> (mission, part)
    missions, started = int(count), 0
    while started < missions or running:
        busy = {k for k, _ in running.values()}
        if started < missions and len(busy) < int(at_once):
            for pid, part in start(endpoint, scenario, Path(folder), started).items():
                running[pid] = (started, part)
            started += 1
            continue
        pid, status = os.wait()
        k, part = running.pop(pid)
        code = os.waitstatus_to_exitcode(status)
        print(json.dumps({"mission": k, "part": part, "code": code}), flush=True)


if __name__ == "__main__":
    main(*sys.argv[1:])
