"""Tiny missions, several at a time, each part a real process that ends as a part ends (by
its console script's entry point, which runs the exit handlers and leaves), made cheaply:
forked from this one, which imported the code once, rather than a fresh interpreter each
(whose imports cost a second and a half of CPU).

    python -m tests.forked_missions ENDPOINT SCENARIO COUNT AT_ONCE

Mission k, on swarm `exits-k` (`swarm_of`), is `coopsense world` and `coopsense agents --ids
0-1` on the router at ENDPOINT; whoever runs this sends each swarm its Stop once its world is
at the mission's end. At most AT_ONCE missions run at a time. Each process's exit code is
printed as it ends, one JSON line (`{"mission": k, "part": "world", "code": 0}`; a signal as
minus its number, as subprocess says it). Nothing here opens a zenoh session: the children are
forked before any runtime of zenoh exists in this process.
"""

from __future__ import annotations

import json
import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # no thread pool to fork with

from coopsense.cli import app as cli  # after the environment it reads

for name in ("world", "agents"):  # the command modules, which the CLI imports on first use
    cli.load_command(name)


def swarm_of(k: int) -> str:
    return f"exits-{k}"


def forked(run: list[str]) -> int:
    """A child running our CLI with the arguments `run` through its console script's entry
    point (`cli.main`), which ends the process as a part's ends."""
    pid = os.fork()
    if pid == 0:
        sys.argv = ["coopsense", *run]
        cli.main()
    return pid


def main(endpoint: str, scenario: str, count: str, at_once: str) -> None:
    running: dict[int, tuple[int, str]] = {}  # pid -> (mission, part)
    missions, started = int(count), 0
    while started < missions or running:
        if started < missions and len({k for k, _ in running.values()}) < int(at_once):
            common = ["-e", endpoint, "--scenario", scenario, "--swarm", swarm_of(started)]
            running[forked(["world", *common])] = (started, "world")
            running[forked(["agents", "--ids", "0-1", *common])] = (started, "sensors")
            started += 1
            continue
        pid, status = os.wait()
        k, part = running.pop(pid)
        code = os.waitstatus_to_exitcode(status)
        print(json.dumps({"mission": k, "part": part, "code": code}), flush=True)


if __name__ == "__main__":
    main(*sys.argv[1:])
