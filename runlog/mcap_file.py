"""An MCAP file writer that takes its messages as ready-made records, many at a time.

mcap's own ``Writer`` takes one message per Python call (~4.5 µs each with its chunk
builder, statistics and index): a two-axis run logged with per-sample messages has 12
messages a sample, which caps the log at ~20,000 samples/s. Here the caller hands over
the bytes of many Message records at once (runlog/mcap_log.py encodes them with
numpy and the kernels of runlog/_numbers.py) together with their log times and
offsets per channel; this writer groups them into zstd chunks with their message indexes
and writes the summary (schemas, channels, statistics, chunk, attachment and metadata
indexes, summary offsets) and the footer that an indexed reader (Foxglove, the ``mcap``
CLI, mcap's Python reader) expects. The single records (header, schemas, channels,
metadata, attachments, chunks, indexes) are serialised by ``mcap.records``.

Format: https://mcap.dev/spec (records, chunk layout, summary section).
"""

from __future__ import annotations

import struct
import threading
import zlib
from concurrent.futures import ThreadPoolExecutor
from collections import defaultdict
from typing import BinaryIO

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Metadata,
                          MetadataIndex, Schema, Statistics, SummaryOffset)

MAGIC = b"\x89MCAP0\r\n"
MESSAGE_HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log time, publish time
MESSAGE_PREFIX = MESSAGE_HEADER.size  # 31 bytes before a message's data
# zstd level 1: on these records (JSON text of numbers) it is ~3x faster than the default
# level 3 and compresses as well (measured on a run's per-sample records: 8.9 vs 9.4 MB of 19 MB).
ZSTD_LEVEL = 1
COMPRESSION_THREADS = 2  # the machine's cores: the stage's loop is over long before its log is
MAX_PENDING_CHUNKS = 8  # compressed chunks waiting to be written, at most (memory: ~8 MB)


def message_record(channel: int, sequence: int, log_time: int, publish_time: int, data: bytes) -> bytes:
    """One Message record's bytes."""
    return MESSAGE_HEADER.pack(Opcode.MESSAGE, MESSAGE_PREFIX - 9 + len(data), channel, sequence & 0xFFFFFFFF,
                               log_time, publish_time) + data


def _span(times: np.ndarray) -> tuple[int, int]:
    """(earliest, latest) of an index entry's log times (ascending within an entry: see :meth:`McapFile.add_records`)."""
    return int(times[0]), int(times[-1])


class _ChunkBuffer:
    """The records of the chunk being built, and per channel the (log time, offset) of each message."""

    def __init__(self) -> None:
        self.pieces: list[bytes] = []
        self.size = 0
        self.index: dict[int, list[tuple[np.ndarray, np.ndarray]]] = defaultdict(list)
        self.start_time: int | None = None
        self.end_time = 0

    def add(self, records: bytes, index: list[tuple[int, np.ndarray, np.ndarray]]) -> None:
        for channel, times, offsets in index:
            if len(times) == 0:
                continue
            self.index[channel].append((times, offsets + self.size))
            low, high = _span(times)
            self.start_time = low if self.start_time is None else min(self.start_time, low)
            self.end_time = max(self.end_time, high)
        self.pieces.append(records)
        self.size += len(records)


class McapFile:
    """Write one MCAP file to ``stream`` (opened for writing, positioned at 0).

    Call :meth:`schema` and :meth:`channel` before a channel's first message; hand
    messages over with :meth:`add_records` (many) or :meth:`add_message` (one); a chunk
    is closed once it holds ``chunk_size`` bytes of records, or by :meth:`flush`.
    :meth:`finish` writes the summary and the footer.
    """

    def __init__(self, stream: BinaryIO, *, library: str, profile: str = "", chunk_size: int = 1 << 20) -> None:
        self._stream = stream
        self._offset = 0
        self.chunk_size = chunk_size
        self._pool = ThreadPoolExecutor(max_workers=COMPRESSION_THREADS, thread_name_prefix="mcap-zstd")
        self._local = threading.local()
        self._pending: list = []
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = defaultdict(int)
        self._message_count = 0
        self._start_time: int | None = None
        self._end_time = 0
        self._chunk = _ChunkBuffer()
        self._write(MAGIC)
        self._write_record(Header(profile=profile, library=library))

    # -- definitions -----------------------------------------------------------------
    def schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._write_record(schema)
        return schema.id

    def channel(self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str]) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding,
                          schema_id=schema_id, metadata=metadata)
        self._channels.append(channel)
        self._write_record(channel)
        return channel.id

    def metadata(self, name: str, data: dict[str, str]) -> None:
        offset = self._offset
        length = self._write_record(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def attachment(self, *, name: str, media_type: str, data: bytes, log_time: int, create_time: int) -> None:
        self.flush_chunk()  # attachments live outside chunks
        offset = self._offset
        length = self._write_record(Attachment(create_time=create_time, log_time=log_time, name=name,
                                               media_type=media_type, data=data))
        self._attachment_indexes.append(AttachmentIndex(offset=offset, length=length, create_time=create_time,
                                                        log_time=log_time, data_size=len(data), name=name,
                                                        media_type=media_type))

    # -- messages ----------------------------------------------------------------------
    def add_records(self, records: bytes, index: list[tuple[int, np.ndarray, np.ndarray]]) -> None:
        """Message records (their bytes end to end) and, per channel, their log times and byte offsets in ``records``.

        ``index`` is ``[(channel, log_times int64, offsets int64), …]`` covering every
        record once, each entry's log times ascending (consecutive samples). The chunk is closed after these records if it has grown past ``chunk_size``.
        """
        for channel, times, _ in index:
            n = len(times)
            if n == 0:
                continue
            self._counts[channel] += n
            self._message_count += n
            low, high = _span(times)
            self._start_time = low if self._start_time is None else min(self._start_time, low)
            self._end_time = max(self._end_time, high)
        self._chunk.add(records, index)
        if self._chunk.size >= self.chunk_size:
            self.flush_chunk(wait=False)

    def add_message(self, channel: int, log_time: int, data: bytes, sequence: int = 0) -> None:
        record = message_record(channel, sequence, log_time, log_time, data)
        self.add_records(record, [(channel, np.array([log_time], dtype=np.int64), np.zeros(1, dtype=np.int64))])

    def flush_chunk(self, wait: bool = True) -> None:
        """Close the chunk being built (if it has any record): compressed, then its message indexes.

        Chunks are compressed on a pool of threads (zstd lets go of the GIL), so that the
        next records are encoded meanwhile; they are written in order. With ``wait`` every
        closed chunk is on the stream when this returns.
        """
        chunk = self._chunk
        if chunk.pieces:
            self._chunk = _ChunkBuffer()
            records = b"".join(chunk.pieces)
            self._pending.append((chunk, records, self._pool.submit(self._compress, records)))
        while self._pending and (wait or self._pending[0][2].done() or len(self._pending) > MAX_PENDING_CHUNKS):
            chunk, records, compressed = self._pending.pop(0)
            self._write_chunk(chunk, records, compressed.result())

    def _compress(self, records: bytes) -> bytes:
        compressor = getattr(self._local, "compressor", None)
        if compressor is None:  # a ZstdCompressor is not to be shared between threads
            compressor = self._local.compressor = zstandard.ZstdCompressor(level=ZSTD_LEVEL, write_checksum=True)
        return compressor.compress(records)

    def _write_chunk(self, chunk: _ChunkBuffer, records: bytes, compressed: bytes) -> None:
        # The chunk's CRC is left at 0 ("not computed", as the format allows): it cost as much as a
        # tenth of the writing; the zstd frame carries its own checksum (xxh64), checked on reading.
        chunk_start = self._offset
        chunk_length = self._write_record(Chunk(
            compression="zstd", data=compressed, message_start_time=chunk.start_time or 0,
            message_end_time=chunk.end_time, uncompressed_crc=0, uncompressed_size=len(records)))
        index_start = self._offset
        offsets = {}
        for channel in sorted(chunk.index):
            times = np.concatenate([t for t, _ in chunk.index[channel]])
            positions = np.concatenate([o for _, o in chunk.index[channel]])
            order = np.argsort(times, kind="stable")  # an index is in log-time order
            entries = np.empty((len(times), 2), dtype="<u8")
            entries[:, 0], entries[:, 1] = times[order], positions[order]
            body = struct.pack("<HI", channel, entries.nbytes) + entries.tobytes()
            offsets[channel] = self._offset
            self._write(struct.pack("<BQ", Opcode.MESSAGE_INDEX, len(body)) + body)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=chunk.start_time or 0, message_end_time=chunk.end_time, chunk_start_offset=chunk_start,
            chunk_length=chunk_length, message_index_offsets=offsets, message_index_length=self._offset - index_start,
            compression="zstd", compressed_size=len(compressed), uncompressed_size=len(records)))

    def flush(self) -> None:
        """Close the chunk being built and hand everything to the stream (``stream.flush()``)."""
        self.flush_chunk()
        self._stream.flush()

    # -- the end -----------------------------------------------------------------------------
    def finish(self) -> None:
        """The data end, the summary section and the footer (the stream stays open)."""
        self.flush_chunk()
        self._write_record(DataEnd(data_section_crc=0))
        summary_start = self._offset
        builder = RecordBuilder()
        groups = []

        def group(opcode: int, records) -> None:
            start = builder.count
            for record in records:
                record.write(builder)
            if builder.count > start:
                groups.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                            group_length=builder.count - start))

        group(Opcode.SCHEMA, self._schemas)
        group(Opcode.CHANNEL, self._channels)
        group(Opcode.STATISTICS, [Statistics(
            attachment_count=len(self._attachment_indexes), channel_count=len(self._channels),
            channel_message_counts=dict(self._counts), chunk_count=len(self._chunk_indexes),
            message_count=self._message_count, metadata_count=len(self._metadata_indexes),
            message_start_time=self._start_time or 0, message_end_time=self._end_time,
            schema_count=len(self._schemas))])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        self._pool.shutdown(wait=False)
        summary_offset_start = summary_start + builder.count
        for offset in groups:
            offset.write(builder)
        summary = builder.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start), crc)
        self._write(summary)
        self._write_record(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                                  summary_crc=crc))
        self._write(MAGIC)
        self._stream.flush()

    # -- bytes -------------------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._offset += len(data)

    def _write_record(self, record) -> int:
        builder = RecordBuilder()
        record.write(builder)
        data = builder.end()
        self._write(data)
        return len(data)
