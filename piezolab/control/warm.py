"""Fill numba's on-disk cache with the kernels the services compile before they say ready.

``python -m piezolab.control.warm`` (``make setup`` runs it after installing; ~3 s on a full cache) compiles,
in one process, what every stage, control service and test process would otherwise compile
for itself at its start: the controllers' Python steps (:func:`~piezolab.control.compiled.warm_up_steps`),
the stage's compiled loop and remote row (:func:`~piezolab.control.compiled.warm_up`) and the
remote client's step (:func:`~piezolab.control.compiled.warm_up_client`). On a cold cache
that is about a minute of compiling on a 2-core machine; each of those processes then loads
the kernels from the cache in well under a second, instead of several of them compiling the
same kernels at once on the same two cores (the test suite starts many).

Numba writes the cache beside the sources (``__pycache__/*.nbi``, ``*.nbc``; or under
``NUMBA_CACHE_DIR``), keyed by the source file's time stamp: a fresh checkout starts cold, and
an edited kernel file is compiled anew. Numba does not see an edit to a file of kernels
*called* by a cached one (docs/architecture.md, "Speed of the loops"): after editing
``hysteresis.py``, ``models/hysteresis_models.py`` or a plant kernel, touch
``control/_stepping.py`` and ``control/_compiled.py`` before warming.
"""

from __future__ import annotations

import sys
import time

from piezolab.control.compiled import warm_up, warm_up_client, warm_up_steps

# (what, how): every kernel compiled before a service reports ready, in the order a stage then a control service would
PARTS = (("controllers' steps", warm_up_steps), ("stage loop and remote row", warm_up),
         ("remote client step", warm_up_client))


def warm() -> list[tuple[str, float]]:
    """Compile (or load) every part of :data:`PARTS`; returns (part, seconds) for each."""
    timings = []
    for name, part in PARTS:
        start = time.perf_counter()
        part()
        timings.append((name, time.perf_counter() - start))
    return timings


def main() -> int:
    start = time.perf_counter()
    for name, seconds in warm():
        print(f"numba cache: {name} {seconds:.1f} s", flush=True)
    print(f"numba cache: warm ({time.perf_counter() - start:.1f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
