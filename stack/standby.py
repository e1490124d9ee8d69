"""A spare service process, started and prepared ahead, that takes over at once when its service dies.

Restarting a service costs its start-up: Python imports numpy, scipy, numba and zenoh, and
the stage and control services load their compiled kernels — 2 to 5 s on a 2-core machine,
before the presence check and the first declaration. ``piezolab up`` (stack/supervise.py)
therefore keeps one spare per service, started with ``--standby``: the spare does all of
that, says ``<what> standing by`` and waits, with no Zenoh session, no port and no file of
the service open (so it cannot be mistaken for the service, nor collide with it). When the
service dies the supervisor writes ``take over`` to the spare's standard input; the spare
then starts exactly as a fresh process would (session, presence check, declarations, ready
line), about a second after the death instead of several.
"""

from __future__ import annotations

import sys

TAKE_OVER = "take over"


def wait_for_takeover(what: str) -> bool:
    """Say ``<what> standing by`` and wait for the supervisor's word; False if it went away (end of input)."""
    print(f"{what} standing by", flush=True)
    for line in sys.stdin:
        if line.strip() == TAKE_OVER:
            return True
    return False
