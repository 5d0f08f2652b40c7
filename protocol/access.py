"""Who may say what on a swarm's keys: Zenoh user/password authentication and ACL rules.

An `AccessPlan` names one user per part of the swarm: `broker` (world, radio and fusion
centre), `admin` (the operator's tools: run, watch, map, fault, stop) and one `sensors-<k>` per
batch of sensors, each with a random password. `router_settings` turns it into the router's
zenoh settings: a usrpwd dictionary (a session without a valid user and password cannot even
connect) and an `access_control` block that denies by default and lets a sensor batch, whose
host is named by its ids (`keys.spec_of`),

- put only on its host's radio/tx/<host> and world/control/<host>,
- subscribe to (and be sent) only its host's world/tick/<host> and radio/rx/<host>, and
  admin/stop and admin/fault,
- serve only its sensors' agent/<i>/map queries and its host's host/<host>/stats, and hold
  only its alive/sensor/<i> and alive/host/<host> tokens,

while broker and admin may use every key of the swarm. So a process running sensors can
neither forge another sensor's frames nor read its traffic (the radio and the world take from a
host only what its name covers); the ACL is applied by the router, before any of our code sees
a message. `make_tls` adds encryption: a certificate authority of the
swarm's own and a router certificate it signed, so parts connect on tls/ endpoints and trust
only that router.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from coopsense.protocol.keys import Keys, spec_of

ALL_MESSAGES = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]
BROKER, ADMIN = "broker", "admin"


@dataclass
class AccessPlan:
    """The users of one swarm: user name -> password, and each sensor batch's ids."""

    swarm: str
    passwords: dict[str, str] = field(default_factory=dict)
    batches: dict[str, list[int]] = field(default_factory=dict)
    client_settings: list[str] = field(default_factory=list)  # what every part adds (TLS)

    @classmethod
    def create(cls, swarm: str, batches: list[list[int]]) -> AccessPlan:
        plan = cls(Keys(swarm).swarm)
        for user in (BROKER, ADMIN):
            plan.passwords[user] = secrets.token_urlsafe(18)
        for k, ids in enumerate(batches):
            user = f"sensors-{k}"
            plan.passwords[user] = secrets.token_urlsafe(18)
            plan.batches[user] = list(ids)
        return plan

    def batch_user(self, ids: list[int]) -> str:
        """The user of the batch running exactly these sensors."""
        for user, mine in self.batches.items():
            if mine == list(ids):
                return user
        raise KeyError(f"no batch runs sensors {ids}")


def acl(plan: AccessPlan) -> dict[str, Any]:
    """The router's `access_control` block for the plan (see the module docstring)."""
    keys = Keys(plan.swarm)
    rules: list[dict[str, Any]] = [
        _rule("trusted", ALL_MESSAGES, ["ingress", "egress"], [f"{keys.prefix}/**"])
    ]
    subjects = [{"id": "trusted", "usernames": [BROKER, ADMIN]}]
    policies = [{"rules": ["trusted"], "subjects": ["trusted"]}]
    for user, ids in plan.batches.items():
        host = spec_of(ids)
        admin_in = [keys.stop, keys.fault]
        served = [*_each(ids, keys.agent_map), keys.host_stats(host)]
        mine = [
            _rule(
                f"{user}-send",
                ["put"],
                ["ingress"],
                [keys.tx(host), keys.control(host), keys.fault_ack(f"sensors-{host}")],
            ),
            # a declared publisher sends only once it knows someone subscribes, and the radio
            # and the world subscribe with wildcards: the host must be told of those
            _rule(
                f"{user}-matched",
                ["declare_subscriber"],
                ["egress"],
                [keys.tx("*"), keys.control("*"), keys.tx(host), keys.control(host)],
            ),
            _rule(
                f"{user}-listen",
                ["declare_subscriber"],
                ["ingress"],
                [keys.tick(host), keys.rx(host), *admin_in],
            ),
            _rule(f"{user}-hear", ["put"], ["egress"], [keys.tick(host), keys.rx(host), *admin_in]),
            _rule(f"{user}-serve", ["declare_queryable"], ["ingress"], served),
            # asked for its maps and counts, also by a query for everyone's; it answers for its own
            _rule(
                f"{user}-asked",
                ["query"],
                ["egress"],
                [keys.agent_map("*"), keys.host_stats("*"), *served],
            ),
            _rule(f"{user}-answer", ["reply"], ["ingress"], served),
            _rule(
                f"{user}-alive",
                ["liveliness_token"],
                ["ingress"],
                [*(keys.alive("sensor", i) for i in ids), keys.alive("host", host)],
            ),
        ]
        rules += mine
        subjects.append({"id": user, "usernames": [user]})
        policies.append({"rules": [r["id"] for r in mine], "subjects": [user]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _rule(
    ident: str, messages: list[str], flows: list[str], key_exprs: list[str]
) -> dict[str, Any]:
    return {
        "id": ident,
        "permission": "allow",
        "messages": messages,
        "flows": flows,
        "key_exprs": key_exprs,
    }


def _each(ids: list[int], *builders: Any) -> list[str]:
    return [build(i) for build in builders for i in ids]


def write_users(plan: AccessPlan, path: Path) -> Path:
    """The usrpwd dictionary (user:password lines), readable by its owner only."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as out:
        out.writelines(f"{user}:{password}\n" for user, password in plan.passwords.items())
    return path


def router_settings(plan: AccessPlan, users_file: Path) -> list[str]:
    """`--cfg`-style KEY=VALUE settings that make a router enforce the plan."""
    return [
        f"transport/auth/usrpwd/dictionary_file={json.dumps(str(users_file))}",
        f"access_control={json.dumps(acl(plan))}",
    ]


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
