"""One service per id on the bus: a service whose id is already there refuses to start.

Two stage services with one id would both answer its queries (a loop's steps split
between two plants); two control services with one id would each know half the jobs
("job not found"). A service looks for its own liveliness token before it declares
anything; peers meet by gossip a moment after a session opens, so it first waits until
it has met the bus's peers (or until it is clearly alone) and asks more than once.
"""

from __future__ import annotations

import time

import zenoh

MEET_PEERS_S = 1.0  # a fresh session meets the rendezvous peer, then by gossip the others
ASKS = 3
ASK_INTERVAL_S = 0.2


class AlreadyOnTheBus(RuntimeError):
    """A service with this id is already running."""


def refuse_if_present(session: zenoh.Session, alive_key: str, what: str) -> None:
    """Raise :class:`AlreadyOnTheBus` if liveliness token ``alive_key`` is held by someone on the bus."""
    deadline = time.monotonic() + MEET_PEERS_S
    while not list(session.info.peers_zid()) and time.monotonic() < deadline:
        time.sleep(0.02)
    for ask in range(ASKS):
        if ask:
            time.sleep(ASK_INTERVAL_S)  # gossip may still be meshing us with the holder
        if any(reply.ok is not None for reply in session.liveliness().get(alive_key, timeout=1.0)):
            raise AlreadyOnTheBus(f"{what} is already on the bus (liveliness token {alive_key}); a second one with "
                                  "the same id would answer its queries too. Stop it first, or give this one another id.")
