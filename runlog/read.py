"""Read run logs back into columns: whole files, and what was flushed of a torn one.

The reader walks the file record by record (the MCAP framing is ``opcode u8, length u64,
body``) and parses records with the ``mcap`` package's record classes. Walking the chunks
itself lets it skip, without decoding, the per-sample messages a block topic already
carries, and stop cleanly at a torn tail: a record whose announced length runs past the
end of the file, or a complete-looking chunk whose CRC or compression does not check out.
"""

from __future__ import annotations

import io
import json
import mmap
import os
import struct
import zlib
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Metadata

from runlog.mcap_log import BLOCK, EVENTS_TOPIC, INTERNAL, LAYOUT, PREDICTION, PROGRESS_TOPIC, TOPIC_SIGNALS

MAGIC = b"\x89MCAP0\r\n"
_HEADER = struct.Struct("<BQ")  # opcode, record length
_CHANNEL_ID = struct.Struct("<H")
_MESSAGE_PREFIX = 2 + 4 + 8 + 8  # channel id, sequence, log time, publish time
_FOOTER_RECORD = 1 + 8 + 8 + 8 + 4


class RunLogError(McapError):
    """A run log that cannot be read, with the reason and the byte offset."""


@dataclass
class RunData:
    """A run log read back. Columns are keyed like the frames (``x.measured``, ``x.w1``, ...);
    a sample that is missing from the file is NaN. ``complete`` is False when the file has no
    footer (a writer that did not close) and only its complete records were read."""

    columns: dict[str, np.ndarray]
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]
    events: list[dict[str, Any]]
    progress: list[dict[str, Any]]
    complete: bool
    notes: list[str] = field(default_factory=list)

    @property
    def run(self) -> dict[str, str]:
        return self.metadata.get("run", {})

    @property
    def run_id(self) -> str | None:
        return self.run.get("run_id")

    @property
    def spec(self) -> dict[str, Any] | None:
        return json.loads(self.run["spec"]) if "spec" in self.run else None

    @property
    def fs(self) -> float | None:
        return float(self.run["fs"]) if "fs" in self.run else None

    @property
    def t0_ns(self) -> int | None:
        return int(self.run["t0_ns"]) if "t0_ns" in self.run else None

    @property
    def software_version(self) -> str | None:
        return self.run.get("piezolab_version")

    def models(self) -> dict[str, dict[str, Any]]:
        """The attached model envelopes, by model name."""
        return {name[len("model/"):-len(".json")]: json.loads(data) for name, data in self.attachments.items()
                if name.startswith("model/") and name.endswith(".json")}


def read_run(path: str | os.PathLike) -> RunData:
    """Read a run log. A file without its footer is read as ``recover`` reads it; in a
    finished file, a record that does not check out raises ``RunLogError``."""
    with _Mapped(path) as data:
        return _Scanner(data, tolerant=not _has_footer(data)).run()


def recover(path: str | os.PathLike) -> RunData:
    """Read every complete record of a run log (typically a writer killed mid-run) and
    ignore the torn tail; ``notes`` says where reading stopped and why."""
    with _Mapped(path) as data:
        return _Scanner(data, tolerant=True).run()


def _has_footer(data: bytes | mmap.mmap) -> bool:
    n = len(data)
    return n >= 8 + _FOOTER_RECORD + 8 and data[n - 8:] == MAGIC and data[n - 8 - _FOOTER_RECORD] == Opcode.FOOTER


class _Mapped:
    def __init__(self, path: str | os.PathLike) -> None:
        self.path = path

    def __enter__(self) -> bytes | mmap.mmap:
        self.file = open(self.path, "rb")
        size = os.fstat(self.file.fileno()).st_size
        self.data: bytes | mmap.mmap = mmap.mmap(self.file.fileno(), 0, access=mmap.ACCESS_READ) if size else b""
        return self.data

    def __exit__(self, *exc: object) -> None:
        if isinstance(self.data, mmap.mmap):
            self.data.close()
        self.file.close()


def _stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


class _Scanner:
    def __init__(self, data: bytes | mmap.mmap, *, tolerant: bool) -> None:
        self.data, self.tolerant = data, tolerant
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: dict[str, bytes] = {}
        self.events: list[dict[str, Any]] = []
        self.progress: list[dict[str, Any]] = []
        self.notes: list[str] = []
        self.handlers: dict[int, Callable[[bytes], None]] = {}
        self.block_families: set[tuple[str, str]] = set()
        self.blocks: dict[str, list[tuple[int, Any]]] = {}
        self.points: dict[str, tuple[list[int], list[Any]]] = {}

    def run(self) -> RunData:
        data_end = self._walk()
        complete = data_end and _has_footer(self.data)
        if data_end and not complete:
            self.notes.append("the data section is whole but the summary or footer after it is torn")
        layout = self.metadata.get("run", {}).get("layout")
        if layout is not None and layout != LAYOUT:
            self.notes.append(f"layout {layout!r} is not {LAYOUT!r}; read as {LAYOUT}")
        return RunData(self._columns(), self.metadata, self.attachments, self.events, self.progress, complete, self.notes)

    # -- framing ------------------------------------------------------------------
    def _walk(self) -> bool:
        data, n = self.data, len(self.data)
        if data[:8] != MAGIC:
            return self._stop(0, "the file does not start with the MCAP magic", always=n >= 8)
        pos = 8
        while pos < n:
            if pos + 9 > n:
                return self._stop(pos, f"torn record header ({n - pos} bytes)")
            opcode, length = _HEADER.unpack_from(data, pos)
            end = pos + 9 + length
            if end > n:
                return self._stop(pos, f"torn record (opcode {opcode:#x}, {length} bytes announced, {n - pos - 9} present)")
            if opcode == Opcode.DATA_END:
                return True
            try:
                self._record(opcode, data[pos + 9:end])
            except Exception as error:  # a record that does not check out: corruption or torn write
                return self._stop(pos, f"record (opcode {opcode:#x}) does not check out: {error}", always=False, error=error)
            pos = end
        return self._stop(pos, "the file ends before its data-end record")

    def _stop(self, offset: int, reason: str, *, always: bool = False, error: Exception | None = None) -> bool:
        if always or not self.tolerant:
            raise RunLogError(f"at byte {offset}: {reason}") from error
        self.notes.append(f"stopped at byte {offset} of {len(self.data)}: {reason}")
        return False

    def _record(self, opcode: int, body: bytes) -> None:
        if opcode == Opcode.CHUNK:
            self._chunk(Chunk.read(_stream(body)))
        elif opcode == Opcode.METADATA:
            metadata = Metadata.read(_stream(body))
            self.metadata[metadata.name] = dict(metadata.metadata)
        elif opcode == Opcode.ATTACHMENT:
            (crc,) = struct.unpack_from("<I", body, len(body) - 4)
            if crc and zlib.crc32(body[:-4]) != crc:
                raise RunLogError("attachment CRC mismatch")
            attachment = Attachment.read(_stream(body))
            self.attachments[attachment.name] = attachment.data
        elif opcode == Opcode.CHANNEL:
            self._channel(Channel.read(_stream(body)))
        elif opcode == Opcode.MESSAGE:
            self._message(body, 0, len(body))
        elif opcode == 0:
            raise RunLogError("opcode 0 is not a record (zeroed or garbage bytes)")
        # Header, schemas (the channel's topic says what a message is), indexes: nothing to do.

    def _chunk(self, chunk: Chunk) -> None:
        if chunk.compression == "zstd":
            records = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        elif chunk.compression == "":
            records = chunk.data
        elif chunk.compression == "lz4":
            import lz4.frame  # only for logs from other writers; ours are zstd

            records = lz4.frame.decompress(chunk.data)
        else:
            raise RunLogError(f"unsupported chunk compression {chunk.compression!r}")
        if len(records) != chunk.uncompressed_size:
            raise RunLogError(f"chunk decompresses to {len(records)} bytes, announced {chunk.uncompressed_size}")
        if chunk.uncompressed_crc and zlib.crc32(records) != chunk.uncompressed_crc:
            raise RunLogError("chunk CRC mismatch")
        pos, n = 0, len(records)
        handlers, unpack, channel_id = self.handlers, _HEADER.unpack_from, _CHANNEL_ID.unpack_from
        while pos < n:
            opcode, length = unpack(records, pos)
            start = pos + 9
            pos = start + length
            if pos > n:
                raise RunLogError("a record runs past the end of its chunk")
            if opcode == Opcode.MESSAGE:
                handler = handlers.get(channel_id(records, start)[0])
                if handler is not None:
                    handler(records[start + _MESSAGE_PREFIX:pos])
            elif opcode == Opcode.CHANNEL:
                self._channel(Channel.read(_stream(records[start:pos])))

    def _message(self, body: bytes, start: int, end: int) -> None:
        handler = self.handlers.get(_CHANNEL_ID.unpack_from(body, start)[0])
        if handler is not None:
            handler(body[start + _MESSAGE_PREFIX:end])

    # -- topics -------------------------------------------------------------------
    def _channel(self, channel: Channel) -> None:
        handler = self._handler(channel.topic)
        if handler is not None:
            self.handlers[channel.id] = handler

    def _handler(self, topic: str) -> Callable[[bytes], None] | None:
        if topic == EVENTS_TOPIC:
            return lambda data: self.events.append(json.loads(data))
        if topic == PROGRESS_TOPIC:
            return lambda data: self.progress.append(json.loads(data))
        parts = topic.split("/")
        if len(parts) < 3 or parts[0]:
            self.notes.append(f"topic {topic!r} is not part of the layout; ignored")
            return None
        axis, rest = parts[1], parts[2:]
        is_block = len(rest) >= 2 and rest[-1] == BLOCK
        name = "/".join(rest[:-1] if is_block else rest)
        if name == INTERNAL:
            column = None
        elif name in TOPIC_SIGNALS:
            column = f"{axis}.{TOPIC_SIGNALS[name]}"
        elif name.startswith(PREDICTION):
            column = f"{axis}.{name}"
        else:
            self.notes.append(f"topic {topic!r} is not part of the layout; ignored")
            return None
        family = (axis, name)
        if is_block:
            self.block_families.add(family)
            if column is None:
                return lambda data: self._internal_block(axis, json.loads(data))
            segments = self.blocks.setdefault(column, [])
            return lambda data: segments.append(_block(json.loads(data)))
        if family in self.block_families:
            return None  # the block topic carries these samples; skip decoding them one by one
        if column is None:
            return lambda data: self._internal_point(axis, json.loads(data))
        ks, values = self.points.setdefault(column, ([], []))

        def point(data: bytes) -> None:
            message = json.loads(data)
            ks.append(message["k"])
            values.append(message["value"])

        return point

    def _internal_block(self, axis: str, message: dict[str, Any]) -> None:
        for name, values in message["values"].items():
            self.blocks.setdefault(f"{axis}.{name}", []).append((int(message["k0"]), values))

    def _internal_point(self, axis: str, message: dict[str, Any]) -> None:
        k = message.pop("k")
        for name, value in message.items():
            ks, values = self.points.setdefault(f"{axis}.{name}", ([], []))
            ks.append(k)
            values.append(value)

    def _columns(self) -> dict[str, np.ndarray]:
        columns: dict[str, np.ndarray] = {}
        for name in sorted(set(self.blocks) | set(self.points)):
            segments = self.blocks.get(name, [])
            ks, values = self.points.get(name, ([], []))
            n = max([k0 + len(v) for k0, v in segments] + [k + 1 for k in ks] + [0])
            column = np.full(n, np.nan)
            if ks:
                column[np.asarray(ks, dtype=np.int64)] = np.asarray(values, dtype=np.float64)
            for k0, v in segments:
                column[k0:k0 + len(v)] = np.asarray(v, dtype=np.float64)
            columns[name] = column
        return columns


def _block(message: dict[str, Any]) -> tuple[int, list[Any]]:
    return int(message["k0"]), message["values"]
