"""Give freed memory back to the system: few malloc arenas, trimmed after every run.

A run's record passes through the backend in large temporary arrays (the chunks of a
co-located run, the fill-in of its log from the control service's record). Freed, that
memory stays in glibc's malloc arenas: glibc gives threads arenas of their own (up to
8 per core), the backend has many threads (uvicorn's worker pool, Zenoh's runtime, one
per stage queue) and each arena keeps its peak. Measured: a 3,000,000-sample run left
the backend at 2.5x its start-up RSS. Two arenas, and ``malloc_trim`` when a run ends,
keep the resident set near what the backend needs now (tests/e2e/test_memory_bounded.py).

And a fixed mmap threshold. glibc serves a block of at least ``M_MMAP_THRESHOLD`` bytes
(128 KiB) with its own mapping, unmapped when freed; but its threshold slides: freeing such
a block raises it to that block's size (up to 32 MiB), and the trim threshold to twice
that. After one long run's temporaries (or one long signal preview) every numpy array up to
32 MiB came from the arenas, and what the next requests freed stayed resident: measured,
after a fuzzer's requests and two 3,000,000-sample runs, ~100 MB of free arena pages that a
``malloc_trim`` returned at once (no live object held them: ``gc`` found no garbage and
tracemalloc counted ~25 MB of Python allocations since start-up). Pinned, a large array
leaves memory when it is freed, whichever request or run freed it. (Only a block for which
the arenas have no free space is mapped: what is received in pieces below the threshold, as
Zenoh receives a large reply, grows the arenas; hence the control service's stored record
comes 100,000 rows a reply, services/control/client.py.)
On a C library without these calls (not glibc) they are no-ops.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

log = logging.getLogger(__name__)
M_ARENA_MAX, M_MMAP_THRESHOLD, M_TRIM_THRESHOLD = -8, -3, -1  # glibc's mallopt parameter numbers
ARENAS = 2
# glibc's own initial values. Setting them stops both sliding; set both, since start-up (the
# imports, numba's compiler) may have moved them already.
MMAP_THRESHOLD = TRIM_THRESHOLD = 128 << 10


def _libc():
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
    except OSError:
        return None
    return libc if libc is not None and hasattr(libc, "mallopt") and hasattr(libc, "malloc_trim") else None


_LIBC = _libc()


def limit_malloc_arenas(arenas: int = ARENAS) -> bool:
    """Cap glibc's malloc arenas and pin its mmap and trim thresholds (call before threads
    start); True if the C library took all three."""
    if _LIBC is None:
        return False
    return all([_LIBC.mallopt(M_ARENA_MAX, arenas), _LIBC.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD),
                _LIBC.mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD)])


def release_free_memory() -> None:
    """Return the free pages of every malloc arena to the system (glibc's ``malloc_trim(0)``)."""
    if _LIBC is not None:
        _LIBC.malloc_trim(0)


def trim_after_runs(event: dict) -> None:
    """A run manager subscriber: trim once a run has ended (its record's memory is free then)."""
    if event.get("type") == "state" and event.get("run", {}).get("status") in ("succeeded", "failed", "aborted",
                                                                               "interrupted"):
        release_free_memory()
