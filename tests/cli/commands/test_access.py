"""`coopsense access`: files a router can use, readable by their owner only."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from typer.testing import CliRunner

from coopsense.cli.app import app
from coopsense.protocol.bus import Bus, BusConfig, BusError, Router, free_tcp_endpoint


def test_the_files_close_a_router_to_strangers_and_open_it_to_the_parts(tmp_path: Path) -> None:
    out = tmp_path / "secrets"
    result = CliRunner().invoke(
        app, ["access", "--swarm", "lab", "--batch", "0-9", "--batch", "10-19", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    for name in ("users.txt", "router.json5", "credentials.txt"):
        assert (out / name).stat().st_mode & 0o077 == 0, name
    passwords = dict(
        line.split()[:2] for line in (out / "credentials.txt").read_text().splitlines()
    )
    assert set(passwords) == {"admin", "broker", "sensors-0", "sensors-1"}
    endpoint = free_tcp_endpoint()
    config = BusConfig(mode="router", listen=[endpoint], config_file=out / "router.json5")

    async def connect(user: str | None) -> bool:
        login = {} if user is None else {"user": user, "password": passwords[user]}
        try:
            async with await Bus.open(BusConfig(mode="client", connect=[endpoint], **login)):
                return True
        except BusError:
            return False

    with Router(config):
        assert asyncio.run(connect("broker"))
        assert asyncio.run(connect("sensors-1"))
        assert not asyncio.run(connect(None))


@pytest.mark.slow
def test_with_tls_only_a_part_that_trusts_the_swarms_authority_connects(tmp_path: Path) -> None:
    out = tmp_path / "secrets"
    args = ["access", "--batch", "0-19", "--tls-host", "localhost", "--out", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    passwords = dict(
        line.split()[:2] for line in (out / "credentials.txt").read_text().splitlines()
    )
    port = free_tcp_endpoint().rsplit(":", 1)[1]
    endpoint = f"tls/localhost:{port}"
    router = BusConfig(mode="router", listen=[endpoint], config_file=out / "router.json5")

    async def connect(trusting: bool) -> bool:
        login: dict[str, str | Path] = {"user": "broker", "password": passwords["broker"]}
        if trusting:
            login["config_file"] = out / "client.json5"
        try:
            async with await Bus.open(BusConfig(mode="client", connect=[endpoint], **login)):
                return True
        except BusError:
            return False

    with Router(router):
        assert asyncio.run(connect(trusting=True))
        assert not asyncio.run(connect(trusting=False))


@pytest.mark.parametrize(
    ("batches", "message"),
    [(["0-9"], "no batch runs sensors"), (["0-12", "10-19"], "in two batches")],
)
def test_batches_must_run_every_sensor_once(
    tmp_path: Path, batches: list[str], message: str
) -> None:
    args = ["access", "--out", str(tmp_path / "s")]
    for b in batches:
        args += ["--batch", b]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2
    assert message in result.output
    assert not (tmp_path / "s").exists()
