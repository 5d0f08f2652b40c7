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
  only its alive/sensor/<i> and alive/host/<host> tokens and its claim/<stamp>/<host>,
- watch (and be told of) the swarm's alive/** and claim/** tokens: whether its world is there,
  which sensors are gone, who claims which ids (a token says only that a part is there),

while broker and admin may use every key of the swarm. So a process running sensors can
neither forge another sensor's frames nor read its traffic (the radio and the world take from a
host only what its name covers); the ACL is applied by the router, before any of our code sees
a message. (The files, the users file and TLS certificates, are made on the cli side:
`cli.mission.secrets`.)
"""

from __future__ import annotations

import json
import secrets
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
        watched = [f"{keys.prefix}/alive/**", keys.claims]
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
                [
                    *(keys.alive("sensor", i) for i in ids),
                    keys.alive("host", host),
                    keys.claim(f"*/{host}"),
                ],
            ),
            # who else is there: the world (a batch ends when its world goes), the other
            # sensors (one gone is sent nothing more) and the claims on ids (of two batches
            # started on the same ids exactly one runs); tokens say only that a part is there
            _rule(f"{user}-watch", ["declare_liveliness_subscriber"], ["ingress"], watched),
            _rule(f"{user}-watched", ["liveliness_token"], ["egress"], watched),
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


def router_settings(plan: AccessPlan, users_file: Path) -> list[str]:
    """`--cfg`-style KEY=VALUE settings that make a router enforce the plan."""
    return [
        f"transport/auth/usrpwd/dictionary_file={json.dumps(str(users_file))}",
        f"access_control={json.dumps(acl(plan))}",
    ]
