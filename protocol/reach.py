"""Why a zenoh session could not reach its router, said in the user's terms.

zenoh's `open` fails with one message whatever happened ("Unable to connect to any of
[tls/...]"); what went wrong it writes only to its own log, which it does not hand to Python.
What zenoh 1.x logs, case by case:

- nothing listens on the port: `Can not create a new TCP link ...: Connection refused`;
- `tcp/` to a router that listens on `tls/`: `Read error on TCP link ...: early eof`;
- `tls/` without the swarm's authority (no `-c client.json5`): `invalid peer certificate:
  UnknownIssuer`;
- no user and password, to a router that asks for them: `Received a close message (reason
  0) in response to an InitSyn`;
- a wrong password, or a user the router does not know: `Received a close message (reason
  GENERIC) in response to an OpenSyn`.

So after a failure `why_unreachable` finds out for itself, step by step, with nothing but
sockets: whether the port answers at all, whether what answers speaks TLS (for a `tcp/`
endpoint), whether its certificate is one the session would trust (for `tls/`); past those,
the router took the connection and refused the session, which leaves its user and password.
It imports no zenoh; `protocol.bus` calls it and reads the trust settings from zenoh's config.
"""

from __future__ import annotations

import re
import socket
import ssl
from dataclasses import dataclass
from pathlib import Path

PROBE_SECONDS = 2.0  # how long a probe waits for the port to answer
# how long it waits for a TLS handshake: a zenoh router on tcp/ never answers one (it waits
# for the rest of a frame), so this is what a diagnosis of a tcp/ endpoint costs
HANDSHAKE_SECONDS = 0.5


@dataclass(frozen=True)
class Trust:
    """What a `tls/` session trusts (zenoh's `transport/link/tls/...`): the system's
    authorities, plus `ca_file` (a PEM file) or `ca_pem` (PEM text); and whether it checks
    that the certificate names the host it connects to (`verify_name`)."""

    ca_file: Path | None = None
    ca_pem: str | None = None
    verify_name: bool = True


def _host_port(address: str) -> tuple[str, int] | None:
    """(host, port) of `host:port` or `[v6]:port`, the endpoint's ?config and #metadata cut."""
    address = re.split(r"[?#]", address, maxsplit=1)[0]
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        return None
    return host.strip("[]"), int(port)


def why_unreachable(endpoint: str, user: str | None, trust: Trust) -> str | None:
    """What stopped a session reaching the router at `endpoint` (`tcp/` or `tls/` only;
    None for another protocol, or an address that is not host:port), with `user` (None:
    none given) and `trust` as its settings said; a probe waits at most PROBE_SECONDS for the
    port, HANDSHAKE_SECONDS for a TLS handshake."""
    proto, _, address = endpoint.partition("/")
    where = _host_port(address)
    if proto not in ("tcp", "tls") or where is None:
        return None
    host, port = where
    said = f"{host}:{port}"
    refused = _connects(host, port)
    if refused is not None:
        return refused
    if proto == "tcp":
        if _speaks_tls(host, port):
            return (
                f"the router on {said} speaks TLS: connect with tls/{said}, and -c the "
                "swarm's client.json5 (`coopsense access --tls-host`)"
            )
    else:
        untrusted = _untrusted(host, port, trust)
        if untrusted is not None:
            return untrusted
    if user is not None:
        why = "a wrong password, a user it does not know, or a router that takes no users"
        return f"the router on {said} refused user {user!r}: {why}"
    return (
        f"the router on {said} refused the session as it opened: it asks for a user and "
        "password (--user, and the password in COOPSENSE_PASSWORD)"
    )


def _connects(host: str, port: int) -> str | None:
    """None if a TCP connection to host:port opens, else what happened."""
    try:
        with socket.create_connection((host, port), timeout=PROBE_SECONDS):
            return None
    except ConnectionRefusedError:
        return (
            f"nothing listens on {host}:{port} (connection refused): is the router running there?"
        )
    except TimeoutError:
        why = "a firewall, or a host that is down?"
        return f"no answer from {host}:{port} within {PROBE_SECONDS:g} s: {why}"
    except socket.gaierror as err:
        return f"no address for {host}: {err.strerror}"
    except OSError as err:
        return f"cannot reach {host}:{port}: {err.strerror or err}"


def _handshake(host: str, port: int, context: ssl.SSLContext) -> None:
    """A TLS handshake with host:port; raises ssl.SSLError or OSError if it fails."""
    with (
        socket.create_connection((host, port), timeout=HANDSHAKE_SECONDS) as raw,
        context.wrap_socket(raw, server_hostname=host),
    ):
        pass


def _speaks_tls(host: str, port: int) -> bool:
    """Whether what listens on host:port completes a TLS handshake (trusting anything)."""
    context = ssl.create_default_context()
    context.check_hostname = False
    context.verify_mode = ssl.CERT_NONE
    try:
        _handshake(host, port, context)
    except (ssl.SSLError, OSError):
        return False
    return True


def _untrusted(host: str, port: int, trust: Trust) -> str | None:
    """None if host:port completes a TLS handshake the session's `trust` accepts, else why
    not."""
    said = f"{host}:{port}"
    try:
        context = ssl.create_default_context()
        if trust.ca_file is not None or trust.ca_pem is not None:
            cafile = str(trust.ca_file) if trust.ca_file is not None else None
            context.load_verify_locations(cafile=cafile, cadata=trust.ca_pem)
        context.check_hostname = trust.verify_name
    except (ssl.SSLError, OSError) as err:
        return f"the swarm's authority ({trust.ca_file or 'its PEM'}) cannot be read: {err}"
    try:
        _handshake(host, port, context)
    except ssl.SSLCertVerificationError as err:
        return (
            f"the router's certificate on {said} is not trusted ({err.verify_message}): -c "
            "the swarm's client.json5, which names the authority that signed it"
        )
    except TimeoutError:
        why = f"no TLS handshake with {said} within {HANDSHAKE_SECONDS:g} s"
        return f"{why}: does the router listen on tcp/{said}?"
    except (ssl.SSLError, ConnectionError) as err:
        why = err.reason if isinstance(err, ssl.SSLError) and err.reason else type(err).__name__
        return f"no TLS handshake with {said} ({why}): does the router listen on tcp/{said}?"
    except OSError as err:
        return f"cannot reach {said}: {err.strerror or err}"
    return None
