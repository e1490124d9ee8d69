"""Whether the services a run depends on are still on the bus (their liveliness tokens).

A run on a service that died used to wait for a query's timeout ("no service answered …
within 30.0 s") or for the next start-up. The executor now follows the tokens of the
control service and of the stage it runs on; when one goes, the run ends within a poll
(~50 ms) with that as its reason.
"""

from __future__ import annotations

import threading
import time

import zenoh


class Presence:
    """Follows liveliness tokens by name (``{"control service control1": "piezolab/control/control1/alive"}``)."""

    def __init__(self, session: zenoh.Session, tokens: dict[str, str]) -> None:
        self._gone: dict[str, str] = {}  # name -> why, in the order they went
        self._session, self._tokens = session, tokens
        self._lock = threading.Lock()
        self._subscribers = []
        for name, key in tokens.items():
            self._subscribers.append(session.liveliness().declare_subscriber(
                key, lambda sample, name=name, key=key: self._on_sample(sample, name, key), history=True))

    def _on_sample(self, sample: zenoh.Sample, name: str, key: str) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            with self._lock:
                self._gone.setdefault(name, f"{name} went away during the run (its liveliness token {key} was withdrawn)")

    def check(self, settle_s: float = 0.2) -> str | None:
        """Ask the bus for each token now (a query that failed may mean its service is gone); the reason, or None.

        A query fails when its service's link closes, which is also when the subscribers hear
        its token go: wait ``settle_s`` for them first. Asking the bus for a token that is not
        there takes the get's whole timeout (1 s), which would delay the run's true reason.
        """
        deadline = time.monotonic() + settle_s
        while time.monotonic() < deadline:
            if (reason := self.reason()) is not None:
                return reason
            time.sleep(0.01)
        for name, key in self._tokens.items():
            if not any(reply.ok is not None for reply in self._session.liveliness().get(key, timeout=1.0)):
                with self._lock:
                    self._gone.setdefault(name, f"{name} went away during the run (its liveliness token {key} is gone)")
        return self.reason()

    def reason(self) -> str | None:
        """Why the run cannot go on (the first service that went), or None."""
        with self._lock:
            return next(iter(self._gone.values()), None)

    def only_gone(self, name: str) -> bool:
        """Whether ``name`` is the one service gone so far."""
        with self._lock:
            return set(self._gone) == {name}

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()


def wait_for_token(session: zenoh.Session, key: str, timeout_s: float, on_wait=lambda: None) -> bool:
    """Until liveliness token ``key`` is on the bus (a service restarted by the supervisor comes back), or the timeout."""
    import time

    deadline = time.monotonic() + timeout_s
    while True:
        if any(reply.ok is not None for reply in session.liveliness().get(key, timeout=1.0)):
            return True
        if time.monotonic() >= deadline:
            return False
        on_wait()
        time.sleep(0.1)
