"""The connection options: declared once, the same on every command that joins a swarm."""

from __future__ import annotations

from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from coopsense.cli.app import app, load_command
from coopsense.cli.commands.connection import Connection, connection_options

# zenoh-python's examples' options, and ours on top (as a user reads them in --help)
EXPECTED = {
    "connect": ("-e", "--connect"),
    "listen": ("-l", "--listen"),
    "mode": ("-m", "--mode"),
    "config": ("-c", "--config"),
    "cfg": ("--cfg",),
    "user": ("--user",),
    "password": ("--password",),
    "swarm": ("--swarm",),
}
JOINS_A_SWARM = ("world", "agents", "watch", "map", "fault", "view")


def _options(name: str) -> dict[str, tuple[str, ...]]:
    command = load_command(name)
    return {p.name: tuple(sorted(p.opts, key=len)) for p in command.params if p.name}


@pytest.mark.parametrize("name", JOINS_A_SWARM)
def test_every_command_that_joins_a_swarm_takes_every_connection_option(name: str) -> None:
    options = _options(name)
    assert {k: options.get(k) for k in EXPECTED} == EXPECTED


def test_the_router_takes_where_it_listens_the_routers_it_joins_and_its_zenoh_config() -> None:
    options = _options("router")
    assert {k for k in EXPECTED if k in options} == {"connect", "listen", "config", "cfg"}
    assert options["connect"] == EXPECTED["connect"]


def test_the_options_reach_the_command_gathered_and_checked(tmp_path: Path) -> None:
    got: list[Connection] = []
    one = typer.Typer()

    @one.command()
    @connection_options()
    def probe(conn: Connection, times: int = 1) -> None:
        got.extend([conn] * times)

    (tmp_path / "z.json5").write_text("{}")
    args = [
        "-e",
        "tcp/127.0.0.1:1",
        "-e",
        "tcp/127.0.0.1:2",
        "-m",
        "peer",
        "--cfg",
        "scouting/delay=1",
    ]
    result = CliRunner().invoke(one, [*args, "-c", str(tmp_path / "z.json5"), "--swarm", "lab"])
    assert result.exit_code == 0, result.output
    (conn,) = got
    assert conn == Connection(
        connect=["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"],
        mode="peer",
        config=tmp_path / "z.json5",
        cfg=["scouting/delay=1"],
        swarm="lab",
    )
    bus = conn.bus()
    assert (bus.connect, bus.mode, bus.overrides) == (conn.connect, "peer", ["scouting/delay=1"])
    assert conn.swarm_name == "lab"


@pytest.mark.parametrize(
    ("args", "said"),
    [
        (["--cfg", "nonsense"], "coopsense: --cfg: override 'nonsense' must look like"),
        (["--swarm", "a/b"], "coopsense: swarm name 'a/b' must be"),
        (["--cfg", "nosuch/key=1"], "coopsense: --cfg nosuch/key=1: zenoh refuses it: unknown key"),
        (["--cfg", "nosuch/key:1"], "coopsense: --cfg nosuch/key:1: zenoh refuses it: unknown key"),
        (["--cfg", "mode=42"], "coopsense: --cfg mode=42: zenoh refuses it: invalid type"),
    ],
)
@pytest.mark.parametrize("command", [["watch", "--once"], ["router"], ["agents", "--ids", "0-9"]])
def test_a_bad_connection_option_exits_2_naming_it(
    command: list[str], args: list[str], said: str
) -> None:
    if command == ["router"] and "--swarm" in args:
        return  # the router takes no --swarm: it carries every swarm
    result = CliRunner().invoke(app, [*command, *args])
    assert result.exit_code == 2
    assert result.stderr.startswith(said), result.stderr
    assert result.stderr.count("\n") == 1


def test_a_zenoh_file_zenoh_cannot_read_exits_2_naming_it(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    result = CliRunner().invoke(app, ["watch", "--once", "-c", str(bad)])
    assert result.exit_code == 2
    assert result.stderr.startswith(f"coopsense: -c/--config {bad}: zenoh cannot read it: ")
    assert result.stderr.count("\n") == 1


def test_a_cfg_written_as_zenoh_pythons_examples_write_it_sets_the_same_key() -> None:
    colon = Connection(cfg=["transport/link/tx/lease:1500"]).bus().to_zenoh()
    equals = Connection(cfg=["transport/link/tx/lease=1500"]).bus().to_zenoh()
    key = "transport/link/tx/lease"
    assert colon.get_json(key) == equals.get_json(key) == "1500"


def test_a_command_without_a_conn_parameter_is_refused_when_declared() -> None:
    def no_conn(times: int = 1) -> None:
        del times

    with pytest.raises(TypeError, match="no_conn takes no `conn` parameter"):
        connection_options()(no_conn)
    with pytest.raises(ValueError, match="no connection option"):
        connection_options(only=("connect", "proxy"))
