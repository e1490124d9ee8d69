"""docs/stage-protocol.md lists every field of the messages it describes (an outside vendor
writes a stage from the page alone): its tables against the pydantic models."""

import re
from pathlib import Path

import pytest

from services.bus.messages import LoopSummary, StageInfo, StageStatus

DOC = (Path(__file__).resolve().parents[2] / "docs" / "stage-protocol.md").read_text()


def _table_fields(after: str) -> list[str]:
    """The first column (backticked names) of the first table after the line ``after``."""
    rest = DOC[DOC.index(after):]
    rows = []
    started = False
    for line in rest.splitlines()[1:]:
        if line.startswith("|"):
            started = True
            match = re.match(r"\|\s*`([a-z_]+)`", line)
            if match:
                rows.append(match.group(1))
        elif started:
            break
    return rows


@pytest.mark.parametrize("model, anchor", [
    (LoopSummary, "`LoopSummary`, sent in the final frame's header"),
    (StageStatus, "Request: no body (or `{}`). Reply: `StageStatus`."),
    (StageInfo, "Request: no body (or `{}`). Reply: `StageInfo`."),
])
def test_the_protocol_tables_list_every_field(model, anchor):
    assert _table_fields(anchor) == list(model.model_fields), model.__name__
