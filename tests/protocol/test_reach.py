"""Why a session could not reach its router, over real routers on loopback: one that is not
there, one that asks for users and passwords, one that speaks TLS under an authority of its
own, each met the wrong way."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from coopsense.cli.app import app
from coopsense.cli.mission.secrets import TlsFiles, make_tls, write_users
from coopsense.protocol.access import AccessPlan, router_settings
from coopsense.protocol.bus import Bus, BusConfig, BusError, Router, free_tcp_endpoint
from coopsense.protocol.reach import Trust, why_unreachable

PLAN = AccessPlan.create("reach", [[0, 1]])


def refusal(config: BusConfig) -> str:
    """What opening a session of `config` fails with (the test fails if it opens)."""

    async def try_it() -> str:
        try:
            async with await Bus.open(config):
                return "opened"
        except BusError as err:
            return str(err)

    said = asyncio.run(try_it())
    assert said != "opened"
    assert "\n" not in said
    assert ".rs:" not in said
    return said


def client(endpoint: str, user: str | None = None, **more: object) -> BusConfig:
    login = {} if user is None else {"user": user, "password": more.pop("password", "guess")}
    return BusConfig.model_validate({"mode": "client", "connect": [endpoint], **login, **more})


@pytest.fixture
def guarded(tmp_path: Path) -> Iterator[str]:
    """A tcp/ router that asks every session for a user and password."""
    users = write_users(PLAN, tmp_path / "users.txt")
    settings = ["scouting/delay=0", *router_settings(PLAN, users)]
    with Router(BusConfig(mode="router", listen=[free_tcp_endpoint()], overrides=settings)) as r:
        yield r.endpoint


def test_nothing_listening_is_said_as_such() -> None:
    endpoint = free_tcp_endpoint()
    port = endpoint.rsplit(":", 1)[1]
    said = refusal(client(endpoint))
    assert said.endswith(
        f"nothing listens on 127.0.0.1:{port} (connection refused): is the router running there?"
    )


def test_a_wrong_password_and_an_unknown_user_are_said_as_refused_users(guarded: str) -> None:
    where = guarded.removeprefix("tcp/")
    for user in ("sensors-0", "eve"):
        said = refusal(client(guarded, user))
        assert f"the router on {where} refused user {user!r}: a wrong password" in said
    # (with the right password it opens: tests/protocol/test_access.py)


def test_no_user_at_a_router_that_asks_for_one_says_what_it_asks(guarded: str) -> None:
    said = refusal(client(guarded))
    assert "refused the session as it opened: it asks for a user and password" in said
    assert "COOPSENSE_PASSWORD" in said


async def _opens(config: BusConfig) -> None:
    async with await Bus.open(config):
        pass


@pytest.fixture
def tls_router(tmp_path: Path) -> Iterator[tuple[str, TlsFiles]]:
    """A router on tls/localhost with a certificate of the swarm's own authority."""
    tls = make_tls(tmp_path / "tls", ["localhost"])
    port = free_tcp_endpoint().rsplit(":", 1)[1]
    config = BusConfig(
        mode="router",
        listen=[f"tls/localhost:{port}"],
        overrides=["scouting/delay=0", *tls.router_settings()],
    )
    with Router(config):
        yield f"localhost:{port}", tls


@pytest.mark.slow
def test_tcp_to_a_tls_router_and_tls_without_its_authority_are_said_as_such(
    tls_router: tuple[str, TlsFiles],
) -> None:
    where, tls = tls_router
    said = refusal(client(f"tcp/{where}"))
    assert f"the router on {where} speaks TLS: connect with tls/{where}" in said
    said = refusal(client(f"tls/{where}"))
    assert f"the router's certificate on {where} is not trusted" in said
    trusting = client(f"tls/{where}", overrides=tls.client_settings())
    asyncio.run(_opens(trusting))  # with the authority it opens: it was the trust


def test_tls_to_a_router_that_listens_on_tcp_is_said_as_such(router_endpoint: str) -> None:
    # the probe alone: zenoh's own open would wait its 10 s TLS handshake timeout first
    where = router_endpoint.removeprefix("tcp/")
    said = why_unreachable(f"tls/{where}", None, Trust())
    assert said is not None
    assert said.startswith(f"no TLS handshake with {where}")
    assert said.endswith(f"does the router listen on tcp/{where}?")


def test_a_command_says_a_wrong_password_in_one_line(guarded: str) -> None:
    args = ["watch", "--once", "-e", guarded, "--user", "admin", "--password", "guess"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 1
    where = guarded.removeprefix("tcp/")
    assert result.stderr == (
        f"coopsense: cannot reach the swarm: cannot open a zenoh client session (connect "
        f"{guarded}): the router on {where} refused user 'admin': a wrong password, a user it "
        "does not know, or a router that takes no users\n"
    )
    assert result.stdout == ""
