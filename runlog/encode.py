"""Message records of a run log's samples, encoded many at a time (docs/mcap-layout.md).

For rows ``k0 … k0 + n - 1`` of a set of topics this builds, per block of
``block_samples`` rows, the block messages of every topic and then the per-sample
messages sample by sample, as the bytes of MCAP Message records with their log times and
offsets (runlog/mcap_file.py takes them as they are). Nothing here is a Python call
per sample: every value's JSON text comes from the kernels of runlog/_numbers.py,
once, for both its block and its per-sample message; a per-sample message has a fixed
layout per topic and call (``{"k":<k>,"value":<v>}``, each number space-padded to the
widest text of the call, which JSON allows), so the records of all topics for all rows
are one (rows, bytes) array that one kernel call per topic fills.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Callable

import numpy as np

from mcap.opcode import Opcode

from runlog._numbers import fill_records, format_indices, json_array, number_texts
from runlog.mcap_file import MESSAGE_PREFIX, message_record

Index = list[tuple[int, np.ndarray, np.ndarray]]


@dataclass
class Topic:
    """One topic's rows: a scalar signal (``fields`` None) or an axis' internal signals (their names)."""

    block_channel: int
    sample_channel: int | None  # None: no per-sample messages
    values: list[np.ndarray]  # one column, or one per field
    fields: list[str] | None = None


class _Layout:
    """The fixed per-sample record of one topic in one call: constant bytes, the index, its values.

    Each number is padded to the widest text among this call's rows (``k_width`` for the
    index, ``widths[c]`` for value column c), so every row's record has the same length.
    """

    def __init__(self, topic: Topic, k_width: int, widths: list[int]) -> None:
        names = topic.fields or ["value"]
        constants = b""
        segments = []

        def constant(data: bytes) -> None:
            nonlocal constants
            segments.append((0, len(constants), len(data)))
            constants += data

        constant(b'{"k":')
        segments.append((1, 0, k_width))
        for i, name in enumerate(names):
            constant(b',"%s":' % name.encode())
            segments.append((2, i, widths[i]))
        constant(b"}")
        self.segments = np.array(segments, dtype=np.int64)
        self.constants = np.frombuffer(constants, dtype=np.uint8)
        self.size = MESSAGE_PREFIX + int(self.segments[:, 2].sum())
        self.header = np.frombuffer(struct.pack("<BQH", Opcode.MESSAGE, self.size - 9, topic.sample_channel), np.uint8)


def encode_rows(topics: list[Topic], k0: int, times: np.ndarray, dt_text: str, block_samples: int,
                on_block: Callable[[bytes, Index], None]) -> None:
    """Hand ``on_block(records, index)`` the records of each block of rows, in time order."""
    n = len(times)
    texts = [[number_texts(column) for column in topic.values] for topic in topics]
    per_sample = [i for i, topic in enumerate(topics) if topic.sample_channel is not None]
    k_width = len(str(k0 + n - 1))
    layouts = {i: _Layout(topics[i], k_width, [int(lengths.max()) for _, lengths in texts[i]]) for i in per_sample}
    row_size = sum(layout.size for layout in layouts.values())
    rows = _sample_records(topics, texts, layouts, k0, k_width, times, row_size) if per_sample else None
    offsets = {}
    at = 0
    for i in per_sample:
        offsets[i] = at
        at += layouts[i].size
    for i0 in range(0, n, block_samples):
        i1 = min(n, i0 + block_samples)
        t_block = int(times[i0])
        pieces, index, size = [], [], 0
        for topic, topic_texts in zip(topics, texts):
            if topic.fields is None:
                values = json_array(*topic_texts[0], i0, i1)
            else:
                values = b"{" + b",".join(b'"%s":%s' % (name.encode(), json_array(*column, i0, i1))
                                          for name, column in zip(topic.fields, topic_texts)) + b"}"
            body = b'{"k0":%d,"dt":%s,"values":%s}' % (k0 + i0, dt_text.encode(), values)
            record = message_record(topic.block_channel, (k0 + i0), t_block, t_block, body)
            index.append((topic.block_channel, np.array([t_block], dtype=np.int64), np.array([size], dtype=np.int64)))
            pieces.append(record)
            size += len(record)
        if rows is not None:
            pieces.append(rows[i0:i1].tobytes())
            starts = size + np.arange(i1 - i0, dtype=np.int64) * row_size
            for i in per_sample:
                index.append((topics[i].sample_channel, times[i0:i1], starts + offsets[i]))
        on_block(b"".join(pieces), index)


def _sample_records(topics, texts, layouts, k0: int, k_width: int, times: np.ndarray, row_size: int) -> np.ndarray:
    """Every topic's per-sample record for every row: (n, row_size) bytes, row i the records of sample k0 + i."""
    n = len(times)
    rows = np.empty((n, row_size), dtype=np.uint8)
    k_text = np.empty((n, k_width), dtype=np.uint8)
    format_indices(k0, k_text)
    sequence = (np.arange(k0, k0 + n, dtype=np.int64) & 0xFFFFFFFF).astype(np.uint64)
    stamps = times.astype(np.uint64)
    at = 0
    for i, layout in layouts.items():
        column_texts = np.stack([text for text, _ in texts[i]])
        fill_records(rows, at, layout.header, sequence, stamps, layout.segments, layout.constants, k_text, column_texts)
        at += layout.size
    return rows
