"""Give freed memory back to the system: few malloc arenas, trimmed after every run.

A run's record passes through the backend in large temporary arrays (the chunks of a
co-located run, the fill-in of its log from the control service's record). Freed, that
memory stays in glibc's malloc arenas: glibc gives threads arenas of their own (up to
8 per core), the backend has many threads (uvicorn's worker pool, Zenoh's runtime, one
per stage queue) and each arena keeps its peak. Measured: a 3,000,000-sample run left
the backend at 2.5x its start-up RSS. Two arenas, and ``malloc_trim`` when a run ends,
keep the resident set near what the backend needs now (tests/e2e/test_memory_bounded.py).
On a C library without these calls (not glibc) both are no-ops.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

log = logging.getLogger(__name__)
M_ARENA_MAX = -8  # glibc's mallopt parameter number
ARENAS = 2


def _libc():
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
    except OSError:
        return None
    return libc if libc is not None and hasattr(libc, "mallopt") and hasattr(libc, "malloc_trim") else None


_LIBC = _libc()


def limit_malloc_arenas(arenas: int = ARENAS) -> bool:
    """Cap glibc's malloc arenas (call before threads start); True if the C library took it."""
    return bool(_LIBC is not None and _LIBC.mallopt(M_ARENA_MAX, arenas))


def release_free_memory() -> None:
    """Return the free pages of every malloc arena to the system (glibc's ``malloc_trim(0)``)."""
    if _LIBC is not None:
        _LIBC.malloc_trim(0)


def trim_after_runs(event: dict) -> None:
    """A run manager subscriber: trim once a run has ended (its record's memory is free then)."""
    if event.get("type") == "state" and event.get("run", {}).get("status") in ("succeeded", "failed", "aborted",
                                                                               "interrupted"):
        release_free_memory()
