"""Every Zenoh key expression piezolab uses, built in one place.

Key space: ``piezolab/<role>/<id>/<topic>`` (DESIGN.md, "The bus").
"""

from __future__ import annotations

import re

PREFIX = "piezolab"
_ID = re.compile(r"^[A-Za-z0-9_-]+$")

# Stage topics (docs/stage-protocol.md describes each).
STAGE_INFO = "info"
STAGE_STATUS = "status"
STAGE_ALIVE = "alive"
STAGE_SESSION = "session"  # liveliness token session/<zenoh id>: which session is the stage (issue 13)
STAGE_ACQUIRE = "acquire"
STAGE_RELEASE = "release"
STAGE_PLAYBACK = "playback"
STAGE_LOOP_RUN = "loop/run"
STAGE_LOOP_OPEN = "loop/open"
STAGE_LOOP_STEP = "loop/step"
STAGE_LOOP_CLOSE = "loop/close"
STAGE_ABORT = "abort"
STAGE_LAST_RECORD = "record"  # the last loop's record, kept until the next operation begins (issue 12)
STAGE_TELEMETRY = "telemetry"
STAGE_PROGRESS = "progress"
STAGE_EVENTS = "events"

STAGE_QUERY_TOPICS = (
    STAGE_INFO, STAGE_STATUS, STAGE_ACQUIRE, STAGE_RELEASE, STAGE_PLAYBACK,
    STAGE_LOOP_RUN, STAGE_LOOP_OPEN, STAGE_LOOP_STEP, STAGE_LOOP_CLOSE, STAGE_ABORT, STAGE_LAST_RECORD,
)
STAGE_PUBLISHED_TOPICS = (STAGE_TELEMETRY, STAGE_PROGRESS, STAGE_EVENTS)


def check_id(identifier: str) -> str:
    """An id is one key chunk: letters, digits, ``_`` and ``-`` (no ``/``, ``*`` or ``$``)."""
    if not _ID.match(identifier):
        raise ValueError(f"id {identifier!r} must match {_ID.pattern} (one Zenoh key chunk)")
    return identifier


def stage(stage_id: str, topic: str) -> str:
    """``piezolab/stage/<id>/<topic>``."""
    return f"{PREFIX}/stage/{check_id(stage_id)}/{topic}"


def stage_id_from_key(key: str) -> str:
    """Inverse of :func:`stage`: the stage id of a stage key."""
    parts = str(key).split("/")
    if len(parts) < 4 or parts[0] != PREFIX or parts[1] != "stage":
        raise ValueError(f"{key!r} is not a stage key ({PREFIX}/stage/<id>/<topic>)")
    return parts[2]


def stage_session(stage_id: str, zid: object) -> str:
    """``piezolab/stage/<id>/session/<zid>``: the liveliness token naming the Zenoh session that is the stage."""
    return stage(stage_id, f"{STAGE_SESSION}/{check_id(str(zid))}")


def all_stages(topic: str) -> str:
    """Key expression matching ``topic`` of every stage, e.g. every liveliness token."""
    return f"{PREFIX}/stage/*/{topic}"


def service(role: str, service_id: str, topic: str) -> str:
    """``piezolab/<role>/<id>/<topic>`` for the ident and control services."""
    return f"{PREFIX}/{check_id(role)}/{check_id(service_id)}/{topic}"
