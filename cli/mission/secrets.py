"""The files that close a swarm to strangers: the users file of an `AccessPlan`
(`protocol.access`), and TLS certificates of the swarm's own authority (made with openssl).
Every secret is readable by its owner only."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from coopsense.protocol.access import AccessPlan


def write_private(path: Path, text: str) -> Path:
    """`text` in a file readable and writable by its owner only (created so: never readable
    by others, not even for an instant)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as out:
        out.write(text)
    return path


def write_users(plan: AccessPlan, path: Path) -> Path:
    """The usrpwd dictionary (user:password lines), readable by its owner only."""
    return write_private(path, "".join(f"{u}:{p}\n" for u, p in plan.passwords.items()))


@dataclass(frozen=True)
class TlsFiles:
    """A certificate authority of our own and the router's certificate, signed by it."""

    ca: Path
    cert: Path
    key: Path

    def router_settings(self) -> list[str]:
        """The router listens on tls/ endpoints with this certificate."""
        return [
            f"transport/link/tls/listen_private_key={json.dumps(str(self.key))}",
            f"transport/link/tls/listen_certificate={json.dumps(str(self.cert))}",
        ]

    def client_settings(self) -> list[str]:
        """A part trusts the router's certificate because this authority signed it."""
        return [f"transport/link/tls/root_ca_certificate={json.dumps(str(self.ca))}"]


class TlsError(RuntimeError):
    """The certificates could not be made (openssl missing or failing)."""


def make_tls(folder: Path, hosts: list[str]) -> TlsFiles:
    """A fresh CA and a router certificate valid for `hosts` (names or IP addresses), made
    with the openssl command; the keys are readable by their owner only."""
    openssl = shutil.which("openssl")
    if openssl is None:
        raise TlsError("openssl is not installed: it makes the certificates")
    folder.mkdir(parents=True, exist_ok=True)
    ca, ca_key = folder / "ca.pem", folder / "ca.key"
    cert, key, csr = folder / "router.pem", folder / "router.key", folder / "router.csr"
    names = ",".join(
        f"IP:{h}" if h.replace(".", "").isdigit() or ":" in h else f"DNS:{h}" for h in hosts
    )
    ext = folder / "router.ext"
    ext.write_text(f"subjectAltName={names}\n")
    steps = [
        ["req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(ca_key), "-out",
         str(ca), "-days", "365", "-subj", "/CN=coopsense swarm CA"],
        ["req", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out", str(csr),
         "-subj", f"/CN={hosts[0]}"],
        ["x509", "-req", "-in", str(csr), "-CA", str(ca), "-CAkey", str(ca_key),
         "-CAcreateserial", "-out", str(cert), "-days", "365", "-extfile", str(ext)],
    ]  # fmt: skip
    for args in steps:
        done = subprocess.run(  # noqa: S603 - the system's openssl with our own arguments
            [openssl, *args], capture_output=True, text=True, check=False
        )
        if done.returncode != 0:
            raise TlsError(f"openssl {args[0]} failed: {done.stderr.strip()[:300]}")
    for secret in (ca_key, key):
        secret.chmod(0o600)
    csr.unlink(missing_ok=True)
    return TlsFiles(ca, cert, key)
