"""What each role may do on the bus: Zenoh access-control rules, enforced by the router.

Authentication (services/bus/auth.py) keeps outsiders off the bus; these rules keep each of
the stack's own roles to its part, so that stolen stage credentials (a stage host is the
most exposed machine of a lab) cannot submit jobs, and no tool can pose as a stage:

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

The rules filter what a router receives from each client (``ingress``), by the user name
the client authenticated with; whatever the router forwards passes (``egress``). Anything
not allowed is dropped: a denied queryable is never asked, a denied query is never answered.

Where these apply: a router (``zenoh_mode = "router"``, the multi-host set-up) accepts
every client's link, so it knows the role behind each message. In peer mode they are not
applied: Zenoh's user/password handshake authenticates only the session that *dials*, so of
two peers one cannot tell the other's role, and a rule that cannot name a sender could only
let everything pass or block the stack. On one host the bus is guarded by the credentials
alone (a process that can read the data directory's bus-secret can act as any role).
"""

from __future__ import annotations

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
    # What the router forwards was checked when it came in.
    _rule("forward", [*WATCH, *SERVE, "query"], ["**"], flows=("egress",)),
]

POLICIES = {
    "stage": ["watch", "serve-stage"],
    "control": ["watch", "serve-control", "command-stages", "read-models"],
    "ident": ["watch", "serve-ident"],
    "backend": ["watch", "command-stages", "submit-jobs"],
    "tool": ["watch", "command-stages"],
}


def access_control() -> dict:
    """The ``access_control`` section of a router's Zenoh config."""
    assert set(POLICIES) == set(ROLES)
    subjects = [{"id": role, "usernames": [user_of(role)]} for role in ROLES]
    policies = [{"id": role, "rules": rules, "subjects": [role]} for role, rules in POLICIES.items()]
    # Every link, whoever is behind it, may receive what the router forwards.
    subjects.append({"id": "any"})
    policies.append({"id": "forward", "rules": ["forward"], "subjects": ["any"]})
    return {"enabled": True, "default_permission": "deny", "rules": RULES, "subjects": subjects, "policies": policies}
