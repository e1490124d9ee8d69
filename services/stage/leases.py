"""Exclusive use of a stage: one lease holder at a time, with a renewable lifetime.

An operation sent without a lease runs under a lease taken for its duration, so a
client that just wants one playback need not acquire first; a second client meanwhile
gets a ``busy`` error naming the holder.
"""

from __future__ import annotations

import secrets
import threading
import time
from dataclasses import dataclass


class StageBusy(RuntimeError):
    """The stage is leased by someone else."""

    def __init__(self, owner: str, expires_in_s: float) -> None:
        super().__init__(f"stage is in use by {owner!r} (lease expires in {expires_in_s:.1f} s unless renewed)")
        self.owner = owner


def new_token() -> str:
    """A lease token: 128 random bits, never derived from anything a status shows."""
    return secrets.token_hex(16)


class BadLease(RuntimeError):
    """A lease token that is unknown or expired."""


@dataclass
class Lease:
    token: str
    owner: str
    ttl_s: float
    expires_at: float
    aborted: bool = False  # an abort came while this lease was held: its operations end (or begin) aborted

    def remaining(self, now: float) -> float:
        return max(0.0, self.expires_at - now)


class LeaseManager:
    def __init__(self, clock=time.monotonic) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._lease: Lease | None = None

    def _current(self) -> Lease | None:
        if self._lease is not None and self._clock() >= self._lease.expires_at:
            self._lease = None
        return self._lease

    @property
    def owner(self) -> str | None:
        with self._lock:
            lease = self._current()
            return lease.owner if lease else None

    def acquire(self, owner: str, ttl_s: float, token: str | None = None) -> Lease:
        """A new lease of a free stage; or, given the current lease's ``token``, that lease renewed.

        The token is the capability: knowing the holder's ``owner`` (which ``status`` shows
        everyone) is not enough to take a held stage over.
        """
        with self._lock:
            lease = self._current()
            now = self._clock()
            if lease is not None:
                if token is None or not secrets.compare_digest(token, lease.token):
                    raise StageBusy(lease.owner, lease.remaining(now))
                lease.owner, lease.ttl_s, lease.expires_at = owner, ttl_s, now + ttl_s
                return lease
            if token is not None:
                raise BadLease("lease: unknown or expired lease; acquire without one")
            self._lease = Lease(new_token(), owner, ttl_s, now + ttl_s)
            return self._lease

    def release(self, token: str) -> None:
        with self._lock:
            lease = self._current()
            if lease is None or not secrets.compare_digest(token, lease.token):
                raise BadLease("lease: unknown or expired lease")
            self._lease = None

    def enter(self, token: str | None, operation: str) -> Lease:
        """Check (and renew) the caller's lease, or take an implicit one for ``operation``."""
        with self._lock:
            lease = self._current()
            now = self._clock()
            if token is None:
                if lease is not None:
                    raise StageBusy(lease.owner, lease.remaining(now))
                self._lease = Lease(new_token(), f"implicit:{operation}", 3600.0, now + 3600.0)
                return self._lease
            if lease is None or not secrets.compare_digest(token, lease.token):
                raise BadLease("lease: unknown or expired lease; acquire the stage again")
            lease.expires_at = now + lease.ttl_s
            return lease

    def leave(self, lease: Lease) -> None:
        """End an implicit lease (explicit leases stay until released or expired)."""
        with self._lock:
            if self._lease is lease and lease.owner.startswith("implicit:"):
                self._lease = None

    def holds(self, lease: Lease) -> bool:
        """Whether ``lease`` is the current one, read without the lock (for a check that must not wait)."""
        return self._lease is lease

    def abort_current(self) -> Lease | None:
        """Mark the current lease aborted (an abort ends its holder's run, also one not begun yet)."""
        with self._lock:
            lease = self._current()
            if lease is not None:
                lease.aborted = True
            return lease

    def drop(self, lease: Lease) -> None:
        """End ``lease`` whoever holds it (its holder is gone)."""
        with self._lock:
            if self._lease is lease:
                self._lease = None

    def renew(self, lease: Lease) -> None:
        with self._lock:
            if self._lease is lease:
                lease.expires_at = self._clock() + lease.ttl_s
