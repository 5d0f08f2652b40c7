"""The README as a newcomer walks it: every snippet that can run on one machine runs, as
written but for loopback addresses, free ports and fewer ticks (tests/readme.py), and does what
the README says it does. Every block of the README is walked here, or named with the test
that already runs its very commands (the command pinned, so a change to the snippet is seen),
or with why it cannot run in a test: a block added to the README fails this test until it is
one of the three.

What is walked here is what no other test runs as the README writes it: the layouts started
by hand (a router, the world, batches; two machines; a router per site; a swarm closed with
access rules and TLS), every `coopsense fault` and zenoh-python client of the README against
a `coopsense run`, the Stop that ends it, a real-time run, and the data blocks. The walks run
two at a time, each in a folder of its own with the README's my.toml; a one-shot command
(access, fault, watch --once) runs in this process (`Walk.run`), the parts as processes of
their own. What each walk took is printed (pytest -s).
"""

from __future__ import annotations

import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh
from typer.testing import CliRunner

from coopsense.cli.app import app
from coopsense.cli.mission.processes import logged
from coopsense.protocol.codec import decode
from coopsense.protocol.messages import FaultAck, MapReply, ScenarioReply
from coopsense.protocol.scenario import Scenario, load_scenario
from tests.processes import wait_for_json
from tests.readme import Localized, Snippet, snippets

TICKS = 10  # every mission of the walk: "fewer ticks"
LONG = 100_000  # a mission that lasts until the walk stops it
WAIT = 120.0  # s: the bound of every wait on a part
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

# blocks not walked here: (a command the block holds, why not, or which test runs it)
NOT_WALKED = {
    ("From Python", 0): (
        "coopsense.emulate(sc)",
        "tests/test_api.py runs emulate and simulate, and the fast tests rmse",
    ),
    ("Faults and the reliability report", 1): (
        "--runs 10",
        "ten reliability runs: minutes; tests/cli/reliability/ runs the same checks",
    ),
    ("Faults and the reliability report", 2): ("--nemesis 1800", "a 30-minute soak by design"),
    ("Recording and replay", 0): (
        "coopsense replay out/mission.mcap",
        "tests/cli/commands/test_recordings.py runs run --record, inspect and replay, and "
        "compares the replay's summary with the run's",
    ),
    ("A filter of your own", 0): (
        "coopsense run --filter examples/gossip_filter.py:Gossip",
        "tests/cli/reports/test_user_filters.py runs run --filter with the example; reproduce "
        "--filter is the whole paper mission with a per-sensor Python filter: about 80 s",
    ),
    ("A filter of your own", 1): (
        "examples/gossip_filter.py:Gossip",
        "tests/examples/test_gossip_filter.py simulates the example's filter, as here",
    ),
    ("Layout", 0): ("protocol/", "the folders of the repository, not a command"),
    ("Many missions: sweeps and error bars", 0): (
        "coopsense sweep --seeds 20 --set radio.loss=0,0.1,0.3",
        "180 missions with a per-sensor Python filter: hours; tests/cli/commands/test_sweep.py "
        "runs sweep, Ctrl-C and --resume on small missions",
    ),
    ("Many missions: sweeps and error bars", 1): (
        '"radio.loss" = [0, 0.1, 0.3]',
        "tests/cli/sweep/test_sweep_file.py reads this very block",
    ),
    ("Many missions: sweeps and error bars", 2): (
        "coopsense sweep --scheduler tcp://192.168.1.10:8786",
        "other machines; tests/cli/sweep/test_cluster.py runs a sweep on Dask's own "
        "LocalCluster (a scheduler and two workers) and compares it with this machine's",
    ),
    ("Watching live in Foxglove", 0): (
        "coopsense view -e tcp/127.0.0.1:7447",
        "tests/cli/commands/test_view.py runs view against a live swarm through a Foxglove "
        "WebSocket client, started as run --view starts it; run --view is a whole real-time "
        "paper mission",
    ),
}
# lines of walked blocks that are not run, and why
NOT_RUN = {
    "python -m pip install": "the walk runs in the installed checkout",
    "python -m pytest": "the walk is part of it",
    "coopsense bench realtime": "a curve of swarm sizes against the clock: minutes",
}
IN_PROCESS = threading.Lock()  # CliRunner swaps the process's streams: one command at a time


class Walk:
    """A folder of its own with the README's my.toml and examples/, the processes a walk
    started there (each logged to NAME.log) and the lines it ran."""

    def __init__(self, folder: Path, toml: str) -> None:
        self.folder = folder
        folder.mkdir(parents=True)
        (folder / "my.toml").write_text(toml)
        shutil.copytree(EXAMPLES, folder / "examples")
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.passwords: dict[str, str] = {}

    def argv(self, words: list[str]) -> tuple[list[str], dict[str, str]]:
        """The `coopsense` command of `words` as this interpreter runs it, and its environment:
        a leading NAME=... is the password of the line's --user, from credentials.txt."""
        env = dict(os.environ, PYTHONUNBUFFERED="1", COLUMNS="200")
        env.pop("COOPSENSE_PASSWORD", None)  # a part's password only where its line gives it
        while words and "=" in words[0] and words[0].split("=")[0].isupper():
            name = words.pop(0).split("=")[0]
            env[name] = self.passwords[words[words.index("--user") + 1]]
        assert words[0] == "coopsense", words
        return [sys.executable, "-m", "coopsense", *words[1:]], env

    def start(self, name: str, words: list[str]) -> subprocess.Popen[bytes]:
        argv, env = self.argv(words)
        with (self.folder / f"{name}.log").open("wb") as log:
            proc = subprocess.Popen(
                argv, cwd=self.folder, stdout=log, stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL, env=env, start_new_session=True,
            )  # fmt: skip
        self.procs[name] = proc
        return proc

    def run(self, words: list[str], code: int = 0) -> Done:
        """Run the one-shot command `words` to its end in this process (our CLI, as its
        console script would run it, in this walk's folder); it must exit with `code`."""
        argv, env = self.argv(words)
        with IN_PROCESS:
            cwd = Path.cwd()
            os.chdir(self.folder)  # the README's relative paths; one command at a time
            try:
                result = CliRunner().invoke(app, argv[3:], env=_changed(env))
            finally:
                os.chdir(cwd)
        done = Done(result.exit_code, result.stdout, result.stderr)
        assert done.code == code, f"{words}: {done.code}\n{done.stdout}{done.stderr}"
        return done

    def said(self, name: str, text: str) -> str:
        """The first line of NAME.log holding `text`, once written (within WAIT)."""
        try:
            return logged(self.folder / f"{name}.log", text, WAIT)
        except TimeoutError as err:
            pytest.fail(f"{err}:\n{(self.folder / f'{name}.log').read_text()}")

    def interrupt(self, name: str) -> int:
        """Ctrl-C to NAME, as a user stops a part; its exit code."""
        self.procs[name].send_signal(signal.SIGINT)
        return self.exit_of(name)

    def exit_of(self, name: str) -> int:
        return self.procs[name].wait(timeout=WAIT)

    def close(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=30)


@dataclass(frozen=True)
class Done:
    """A one-shot command's exit code and what it printed."""

    code: int
    stdout: str
    stderr: str


def _changed(env: dict[str, str]) -> dict[str, str | None]:
    """What `env` changes of this process's environment (None: unset), for CliRunner."""
    changed: dict[str, str | None] = {k: v for k, v in env.items() if os.environ.get(k) != v}
    return changed | {k: None for k in os.environ if k not in env}


def lines(snippet: Snippet, here: Localized) -> Iterator[list[str]]:
    """The command lines of a shell snippet as they run here, but those NOT_RUN."""
    for text in snippet.body.splitlines():
        for command in text.split("&&"):
            words = here.line(command)
            if words is not None and not any(command.strip().startswith(n) for n in NOT_RUN):
                yield words


# -- the walks: each takes the README's snippets by key and its own folder -----------------


def walk_by_hand(walk: Walk, snippet: Snippet) -> None:
    """A layout of parts started by hand (a router first, then the world and the batches; a
    watch once the mission is under way): the world says it is over, writes what --out asks,
    and once the user stops the world the batches end with 0 by themselves."""
    here = Localized(TICKS)
    routers, watches, batches = [], [], []
    for k, words in enumerate(lines(snippet, here)):
        command = words[words.index("coopsense") + 1] if "coopsense" in words else words[0]
        if command in ("world", "agents", "watch") and "--scenario" not in words:
            words += ["--scenario", "my.toml"]  # fewer ticks: the same for every part
        if command == "access":
            walk.run(words)
            out = Path(walk.folder, words[words.index("--out") + 1])
            table = (out / "credentials.txt").read_text().splitlines()
            walk.passwords = dict(line.split()[:2] for line in table)
        elif command == "router":
            walk.start(f"router-{k}", words)
            walk.said(f"router-{k}", "router listening on")  # "start the router first"
            routers.append(f"router-{k}")
        elif command == "watch":
            watches.append(words)
        else:
            walk.start(command if command == "world" else f"{command}-{k}", words)
            if command == "agents":
                batches.append(f"{command}-{k}")
    walk.said("world", "the mission is under way")
    for words in watches:  # a live table: once, here
        shown = walk.run([*words, "--once"]).stdout
        assert "sensor" in shown
    over = walk.said("world", "the mission is over after")
    assert f"after {TICKS} ticks" in over
    world_args = walk.procs["world"].args
    assert isinstance(world_args, list)
    if "--out" in world_args:
        out = walk.folder / str(world_args[world_args.index("--out") + 1])
        report = wait_for_json(out / "metrics.json", WAIT)  # written after the end
        scenario = report["scenario"]
        assert isinstance(scenario, dict)
        assert (scenario["ticks"], scenario["sensors"]) == (TICKS, 20)
    assert walk.interrupt("world") == 130
    for name in batches:  # its world stopped after the mission: a batch exits 0
        assert walk.exit_of(name) == 0, (walk.folder / f"{name}.log").read_text()
    for name in routers:
        assert walk.interrupt(name) == 130


class Plain:
    """zenoh-python's example clients (z_get_liveliness, z_sub, z_get, z_put) as the README
    runs them: `-m client -e ENDPOINT --no-multicast-scouting`, a plain zenoh session."""

    def __init__(self, endpoint: str) -> None:
        config = zenoh.Config()
        config.insert_json5("mode", json.dumps("client"))
        config.insert_json5("connect/endpoints", json.dumps([endpoint]))
        config.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(config)
        self.heard: dict[str, queue.Queue[bytes]] = {}

    def __call__(self, words: list[str]) -> list[bytes]:
        """What the example of `words` prints at once (each reply's payload); a z_sub only
        subscribes, and `heard(key)` is what it has printed since."""
        script, option, key = words[1], words[2], words[3]
        if script == "z_get_liveliness.py":
            replies = self.session.liveliness().get(key, timeout=10.0)
            return [str(r.ok.key_expr).encode() for r in replies if r.ok is not None]
        if script == "z_sub.py":
            got = self.heard[key] = queue.Queue()
            self.session.declare_subscriber(key, lambda s: got.put(s.payload.to_bytes()))
            return []
        if script == "z_get.py":
            replies = self.session.get(key, timeout=10.0)
            return [r.ok.payload.to_bytes() for r in replies if r.ok is not None]
        assert (script, option, words[4]) == ("z_put.py", "-k", "-p"), words
        self.session.put(key, words[5].encode())
        return []

    def first(self, key: str) -> bytes:
        """The first sample the z_sub of `key` prints (within WAIT), kept for `printed`."""
        sample = self.heard[key].get(timeout=WAIT)
        self.heard[key].put(sample)
        return sample

    def printed(self, key: str) -> list[bytes]:
        """What the z_sub of `key` has printed so far."""
        got: list[bytes] = []
        while not self.heard[key].empty():
            got.append(self.heard[key].get_nowait())
        return got

    def close(self) -> None:
        self.session.close()  # type: ignore[no-untyped-call]  # zenoh's stubs leave it untyped


def walk_faults_and_tools(walk: Walk, setup: Snippet, faults: Snippet, tools: Snippet) -> None:
    """The set-up's `coopsense run` (listening where -l says, long), the README's zenoh-python
    clients on its swarm, every `coopsense fault` of the README attached to it (each answered,
    exit 0), then the README's hand-written Stop, which ends the run as a stop in one line."""
    here = Localized(TICKS)
    endpoint = f"tcp/127.0.0.1:{here.port(1)}"
    (run,) = [w for w in lines(setup, here) if w[:2] == ["coopsense", "run"]]
    walk.start("run", [*run, "-l", endpoint, "--ticks", str(LONG)])
    walk.said("run", f"router on {endpoint}")
    deadline = time.monotonic() + WAIT
    while True:
        try:
            plain = Plain(endpoint)
            break
        except zenoh.ZError:
            assert time.monotonic() < deadline, "the run's router never came"
            time.sleep(0.2)
    try:
        client = ["-m", "client", "-e", endpoint, "--no-multicast-scouting"]
        tools_lines = list(lines(tools, here))
        for words in tools_lines:  # the subscribers first: the states say it is under way
            if words[1] == "z_sub.py":
                plain([*words, *client])
        (state,) = [w[3] for w in tools_lines if w[3].endswith("world/state")]
        plain.first(state)
        for words in tools_lines:
            if words[1] in ("z_get_liveliness.py", "z_get.py"):
                printed = plain([*words, *client])
                assert printed, words
                if words[1] == "z_get.py" and words[3].endswith("world/scenario"):
                    assert decode(printed[0], ScenarioReply).swarm == "default"
                elif words[1] == "z_get.py":
                    assert decode(printed[0], MapReply).source == "sensor/3"
                else:
                    assert b"coopsense/default/alive/world/0" in printed
        for words in lines(faults, here):
            answers = walk.run([*words, "-e", endpoint]).stdout.splitlines()
            assert answers, words
            assert all(": " in a for a in answers), answers  # one line per part
            if "--sensors" in words:  # the batch running them does it, and says so
                assert any(a.startswith("sensors-") and "refused" not in a for a in answers)
        subs = [w[3] for w in tools_lines if w[1] == "z_sub.py"]
        for key in subs:
            assert plain.printed(key), key  # every z_sub printed samples meanwhile
        (stop,) = [w for w in tools_lines if w[1] == "z_put.py"]
        plain(stop)
        assert walk.exit_of("run") == 130
    finally:
        plain.close()
    last = (walk.folder / "run.log").read_text().strip().splitlines()[-1]
    assert last.startswith("coopsense: the mission was stopped at tick "), last
    assert last.endswith("(reason 'done'): every part ends at a Stop, so it has no outputs")
    assert not any((walk.folder / "out" / "run").iterdir())


def walk_realtime(walk: Walk, snippet: Snippet) -> None:
    """The real-time run (30 ticks: 3 s at 10 a second), as a process of its own."""
    for k, words in enumerate(lines(snippet, Localized(TICKS * 3))):
        walk.start(f"run-{k}", words)
        assert walk.exit_of(f"run-{k}") == 0, (walk.folder / f"run-{k}.log").read_text()
        assert "default map: stream" in (walk.folder / f"run-{k}.log").read_text()


def walk_data(snippets_: dict[tuple[str, int], Snippet], folder: Path) -> None:
    """The blocks that are data: the scenario TOML loads as a scenario, and the JSON of the
    key-space section is a FaultAck our parts read."""
    scenario = folder / "scenario.toml"
    scenario.write_text(snippets_["Scenarios", 0].body)
    assert load_scenario(scenario).sensors.count == 30
    ack = snippets_["The key space and the encodings, for other tools", 0].body.strip()
    assert decode(ack.encode(), FaultAck).detail == "applies it from tick 55"


WALKS: dict[str, tuple[list[tuple[str, int]], Callable[..., None]]] = {
    "faults and tools": (
        [
            ("Set-up (a fresh machine with Python 3.11+ and pip)", 0),
            ("Faults and the reliability report", 0),
            ("The key space and the encodings, for other tools", 1),
        ],
        walk_faults_and_tools,
    ),
    "by hand": ([("Running the parts by hand", 1)], walk_by_hand),
    "two machines": ([("A swarm over two machines", 0)], walk_by_hand),
    "a router per site": ([("A router per site", 0)], walk_by_hand),
    "access": ([("Closing the swarm to strangers", 0)], walk_by_hand),
    "real time": ([("Real time", 0)], walk_realtime),
}
DATA = [("Scenarios", 0), ("The key space and the encodings, for other tools", 0)]
MY_TOML = ("Running the parts by hand", 0)


def test_every_block_of_the_readme_is_walked_or_said_why_not() -> None:
    found = {s.key: s for s in snippets()}
    walked = [k for keys_, _ in WALKS.values() for k in keys_] + DATA + [MY_TOML]
    assert sorted(found) == sorted([*walked, *NOT_WALKED])
    assert len(set(walked)) == len(walked)
    for key, (command, _) in NOT_WALKED.items():
        assert command in found[key].body, key  # still the snippet that was judged


def test_a_line_is_changed_only_in_its_addresses_ports_and_ticks() -> None:
    here = Localized(ticks=10)
    site1 = here.line("coopsense router -l tcp/0.0.0.0:7447 -e tcp/192.168.2.10:7447  # hi")
    assert here.line("# site 2 (192.168.2.10): its router") is None
    site2 = here.line("coopsense agents -e tcp/127.0.0.1:7447 --ticks 300 --ids 0-19")
    one, two = here.ports[1], here.ports[2]
    assert one != two
    assert site1 == ["coopsense", "router", "-l", f"tcp/127.0.0.1:{one}", "-e",
                     f"tcp/127.0.0.1:{two}"]  # fmt: skip
    assert site2 == ["coopsense", "agents", "-e", f"tcp/127.0.0.1:{two}", "--ticks", "10",
                     "--ids", "0-19"]  # fmt: skip
    assert here.line("coopsense access --tls-host 192.168.1.10 --out s") == [
        "coopsense", "access", "--tls-host", "127.0.0.1", "--out", "s"
    ]  # fmt: skip
    assert here.text('ticks = 300\n[sensors]\n{"ticks": 100}') == (
        'ticks = 10\n[sensors]\n{"ticks": 10}'
    )


@pytest.mark.slow
def test_the_readme_walks(tmp_path: Path) -> None:
    by_key = {s.key: s for s in snippets()}
    toml = Localized(TICKS).text(by_key[MY_TOML].body)
    assert load_scenario_text(tmp_path, toml).sensors.count == 20  # the batches' 0-9, 10-19
    walk_data(by_key, tmp_path)
    took: dict[str, float] = {}

    def one(name: str) -> None:
        keys, walker = WALKS[name]
        walk = Walk(tmp_path / name.replace(" ", "-"), toml)
        started = time.monotonic()
        try:
            walker(walk, *(by_key[k] for k in keys))
        finally:
            walk.close()
            took[name] = time.monotonic() - started

    with ThreadPoolExecutor(max_workers=2) as pool:
        for future in [pool.submit(one, name) for name in WALKS]:
            future.result()
    print({k: round(v, 1) for k, v in took.items()})


def load_scenario_text(folder: Path, toml: str) -> Scenario:
    path = folder / "my.toml"
    path.write_text(toml)
    return load_scenario(path)
