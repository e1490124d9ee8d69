"""What each role may do on the bus: Zenoh access-control rules, enforced on ingress.

Authentication (services/bus/auth.py, services/bus/certs.py) keeps outsiders off the bus;
these rules keep each of the stack's own roles to its part, so that stolen stage
credentials (a stage host is the most exposed machine of a lab) cannot submit jobs, and no
tool can pose as a stage:

=========  ============================================================================
role       may send (besides watching: subscribing and liveliness queries, everywhere)
=========  ============================================================================
stage      queryables, replies, publications and liveliness tokens under piezolab/stage/**
control    the same under piezolab/control/**; queries to stages; reads of identified
           models (piezolab/ident/*/models/**, piezolab/ident/*/jobs/status)
ident      queryables, replies, publications and liveliness tokens under piezolab/ident/**
backend    queries to every service: the only role that submits jobs
tool       queries to stages (``piezolab stages``, the conformance suite, benchmarks)
=========  ============================================================================

The rules filter what a node receives on each link (``ingress``), by the role behind that
link; whatever a node sends passes (``egress``: it was checked where it came in, or it is
the node's own). Anything not allowed is dropped: a denied queryable is never asked, a
denied query is never answered.

Where they apply, and how a sender is named:

- **a router** (``zenoh_mode = "router"``, the multi-host set-up) accepts every client's
  link, so it learns each client's role from the user it authenticated with (``by="user"``);
- **every peer** of the embedded default (peer mode, ``bus_auth = "auto"``): every link is
  mutual TLS and both ends present a role certificate of the stack's CA, so each peer names
  the other by the certificate's common name (``by="certificate"``). User/password alone
  would not do here: its handshake authenticates only the session that *dials*, so of two
  peers one could not tell the other's role. Peers route peer-to-peer (no peer forwards
  another's messages), so the link a message comes in on is its sender's.

With ``bus_auth = "usrpwd"`` in peer mode the rules are not applied: the credentials alone
guard the bus. In every set-up a process that can read the data directory's bus-secret and
certificates can act as any role.
"""

from __future__ import annotations

from typing import Literal

from services.bus.auth import ROLES, user_of

WATCH = ["declare_subscriber", "liveliness_query", "declare_liveliness_subscriber"]
SERVE = ["declare_queryable", "reply", "put", "delete", "liveliness_token"]


def _rule(rule_id: str, messages: list[str], key_exprs: list[str], flows: tuple[str, ...] = ("ingress",)) -> dict:
    return {"id": rule_id, "messages": messages, "flows": list(flows), "permission": "allow", "key_exprs": key_exprs}


RULES = [
    _rule("watch", WATCH, ["piezolab/**"]),
    _rule("serve-stage", SERVE, ["piezolab/stage/**"]),
    _rule("serve-control", SERVE, ["piezolab/control/**"]),
    _rule("serve-ident", SERVE, ["piezolab/ident/**"]),
    _rule("command-stages", ["query"], ["piezolab/stage/**"]),
    _rule("read-models", ["query"], ["piezolab/ident/*/models/**", "piezolab/ident/*/jobs/status"]),
    _rule("submit-jobs", ["query"], ["piezolab/control/**", "piezolab/ident/**"]),
    # What a node sends was checked where it came in, or is its own.
    _rule("forward", [*WATCH, *SERVE, "query"], ["**"], flows=("egress",)),
]

POLICIES = {
    "stage": ["watch", "serve-stage"],
    "control": ["watch", "serve-control", "command-stages", "read-models"],
    "ident": ["watch", "serve-ident"],
    "backend": ["watch", "command-stages", "submit-jobs"],
    "tool": ["watch", "command-stages"],
}


def access_control(*, by: Literal["user", "certificate"]) -> dict:
    """The ``access_control`` section of a router's (``by="user"``) or a peer's (``by="certificate"``)
    Zenoh config: each link's sender is named by its authenticated user or its certificate's common name."""
    assert set(POLICIES) == set(ROLES)
    field = {"user": "usernames", "certificate": "cert_common_names"}[by]
    subjects = [{"id": role, field: [user_of(role)]} for role in ROLES]
    policies = [{"id": role, "rules": rules, "subjects": [role]} for role, rules in POLICIES.items()]
    # Every link, whoever is behind it, may receive what the node sends.
    subjects.append({"id": "any"})
    policies.append({"id": "forward", "rules": ["forward"], "subjects": ["any"]})
    return {"enabled": True, "default_permission": "deny", "rules": RULES, "subjects": subjects, "policies": policies}
