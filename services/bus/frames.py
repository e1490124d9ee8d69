"""Binary sample frames: a small self-describing layout for blocks of samples.

Layout (all integers little-endian), version 1::

    offset  size  field
    0       4     magic  b"PZLF"
    4       2     version (uint16) = 1
    6       2     n_columns (uint16)
    8       4     n_samples (uint32)
    12      4     header_length (uint32): bytes of the JSON header
    16      8     start_index (uint64): sample index k of the first row
    24      H     header: UTF-8 JSON object, with at least "columns": [names]
    24+H    P     zero padding so the data starts at a multiple of 8
    ...     8*C*N data: C columns of N float64 little-endian, column after column

Column names are ``<axis>.<signal>`` (e.g. ``x.measured``). The JSON header carries
whatever else the message needs (request fields, summaries). docs/stage-protocol.md
quotes this layout; keep the two in step.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

MAGIC = b"PZLF"
VERSION = 1
_FIXED = struct.Struct("<4sHHIIQ")  # 24 bytes
MAX_COLUMNS = 65535


class FrameError(ValueError):
    """A frame that cannot be decoded, with the reason."""


@dataclass(frozen=True)
class Frame:
    """A block of samples: named float64 columns of equal length plus a JSON header."""

    columns: dict[str, np.ndarray]
    start_index: int = 0
    header: dict[str, Any] = field(default_factory=dict)

    @property
    def n_samples(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0


def encode(columns: Mapping[str, np.ndarray], *, start_index: int = 0, header: Mapping[str, Any] | None = None) -> bytes:
    """Pack columns (equal lengths, cast to float64) into one frame."""
    names = list(columns)
    if len(names) > MAX_COLUMNS:
        raise FrameError(f"at most {MAX_COLUMNS} columns, got {len(names)}")
    arrays = [np.ascontiguousarray(columns[name], dtype="<f8") for name in names]
    n_samples = len(arrays[0]) if arrays else 0
    for name, array in zip(names, arrays):
        if array.ndim != 1 or len(array) != n_samples:
            raise FrameError(f"column {name!r} has shape {array.shape}, expected ({n_samples},)")
    meta = dict(header or {})
    meta["columns"] = names
    header_bytes = json.dumps(meta, separators=(",", ":"), allow_nan=False).encode()
    padding = (-(_FIXED.size + len(header_bytes))) % 8
    parts = [_FIXED.pack(MAGIC, VERSION, len(names), n_samples, len(header_bytes), start_index), header_bytes, b"\0" * padding]
    parts.extend(array.tobytes() for array in arrays)
    return b"".join(parts)


def decode(data: bytes | bytearray | memoryview) -> Frame:
    """Unpack a frame; the columns are read-only views on ``data`` when it is immutable."""
    buffer = memoryview(data)
    if len(buffer) < _FIXED.size:
        raise FrameError(f"frame of {len(buffer)} bytes is shorter than its {_FIXED.size}-byte fixed header")
    magic, version, n_columns, n_samples, header_length, start_index = _FIXED.unpack_from(buffer)
    if magic != MAGIC:
        raise FrameError(f"bad magic {bytes(magic)!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise FrameError(f"frame version {version} is not supported (this side speaks {VERSION})")
    data_offset = _FIXED.size + header_length + ((-(_FIXED.size + header_length)) % 8)
    expected = data_offset + 8 * n_columns * n_samples
    if len(buffer) != expected:
        raise FrameError(f"frame is {len(buffer)} bytes, its header announces {expected}")
    try:
        header = json.loads(bytes(buffer[_FIXED.size:_FIXED.size + header_length]))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise FrameError(f"frame header is not JSON: {error}") from None
    if not isinstance(header, dict):
        raise FrameError(f"frame header must be a JSON object, got {type(header).__name__}")
    names = header.pop("columns", None)
    if not isinstance(names, list) or len(names) != n_columns:
        raise FrameError(f"frame header must list {n_columns} column names")
    if not all(isinstance(name, str) for name in names) or len(set(names)) != len(names):
        raise FrameError(f"frame column names must be distinct strings, got {names!r}")
    values = np.frombuffer(buffer, dtype="<f8", count=n_columns * n_samples, offset=data_offset)
    values = values.reshape(n_columns, n_samples)
    return Frame(columns={name: values[i] for i, name in enumerate(names)}, start_index=start_index, header=header)


def concatenate(frames: list[Frame]) -> dict[str, np.ndarray]:
    """Join consecutive frames (ordered by start_index) into whole columns, checking there is no gap."""
    if not frames:
        return {}
    ordered = sorted(frames, key=lambda frame: frame.start_index)
    expected = ordered[0].start_index
    for frame in ordered:
        if frame.start_index != expected:
            raise FrameError(f"frames leave a gap: expected start {expected}, got {frame.start_index}")
        expected += frame.n_samples
    names = list(ordered[0].columns)
    return {name: np.concatenate([frame.columns[name] for frame in ordered]) for name in names}


def row_prefix(data: bytes, n_columns: int) -> bytes:
    """The bytes of a one-row frame before its values: its header and column names.

    Every one-row frame of the same layout (header, columns) starts with these bytes and
    has its ``n_columns`` float64 values after them, 8-aligned: the remote loop reads and
    writes such frames without JSON (docs/stage-protocol.md §13).
    """
    return bytes(data[: len(data) - 8 * n_columns])
