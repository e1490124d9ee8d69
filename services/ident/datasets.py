"""Turn files and stage recordings into :class:`piezolab.datasets.Dataset` records.

CSV: a header row naming at least ``u`` and ``y`` (command in V, output in µm), and
optionally ``t`` (seconds) or ``k`` (sample index); the sample rate is given by the user.
MCAP: a log written by piezolab (docs/mcap-layout.md); one axis' applied command and
measured output. A bad file raises :class:`~piezolab.datasets.DatasetError` naming the
column (or ``file``) and is never stored.
"""

from __future__ import annotations

import csv
import tempfile
from pathlib import Path
from typing import Mapping

import numpy as np

from piezolab.datasets import Dataset, DatasetError, make_dataset

MAX_FILE_BYTES = 512 * 1024 * 1024


def from_csv(data: bytes, fs: float, *, name: str = "") -> Dataset:
    """Parse CSV bytes (UTF-8, comma or semicolon separated, ``#`` comment lines allowed)."""
    if len(data) > MAX_FILE_BYTES:
        raise DatasetError("file", f"is {len(data)} bytes; the limit is {MAX_FILE_BYTES}")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        raise DatasetError("file", f"is not UTF-8 text ({error.reason} at byte {error.start}); is it really a CSV?") from None
    lines = [line for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        raise DatasetError("file", "is empty")
    dialect = csv.Sniffer().sniff(lines[0], delimiters=",;\t") if any(c in lines[0] for c in ",;\t") else csv.excel
    rows = list(csv.reader(lines, dialect))
    header = [cell.strip().lower() for cell in rows[0]]
    for required in ("u", "y"):
        if required not in header:
            raise DatasetError(required, f"column {required!r} is missing; the header has {rows[0]} (need u and y, optionally t or k)")
    columns: dict[str, list[float]] = {name_: [] for name_ in header}
    for row_number, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise DatasetError("file", f"line {row_number} has {len(row)} fields, the header has {len(header)}")
        for column, cell in zip(header, row):
            try:
                columns[column].append(float(cell))
            except ValueError:
                raise DatasetError(column, f"line {row_number}: {cell!r} is not a number") from None
    time_columns = {key: columns[key] for key in ("t", "k") if key in columns}
    return make_dataset(columns["u"], columns["y"], fs, name=name, source="csv", **time_columns)


def from_recording(columns: Mapping[str, np.ndarray], fs: float, *, axis: str = "x", name: str = "",
                   meta: dict | None = None) -> Dataset:
    """A stage recording's ``<axis>.applied`` (what the plant saw) and ``<axis>.measured``."""
    for signal in ("applied", "measured"):
        if f"{axis}.{signal}" not in columns:
            raise DatasetError(f"{axis}.{signal}", f"column {axis}.{signal} is missing; the recording has {sorted(columns)}")
    return make_dataset(columns[f"{axis}.applied"], columns[f"{axis}.measured"], fs, name=name, source="stage", meta=meta)


def from_mcap(data: bytes, fs: float | None = None, *, axis: str = "x", name: str = "") -> Dataset:
    """A piezolab MCAP run log: the axis' applied command and measured output."""
    from runlog.read import read_run

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "upload.mcap"
        path.write_bytes(data)
        try:
            run = read_run(path)
        except Exception as error:  # the reader's own errors vary with the damage
            raise DatasetError("file", f"is not a readable MCAP file ({type(error).__name__}: {error})") from None
    if "run" not in run.metadata:
        raise DatasetError("file", "is not a readable piezolab MCAP run log (no 'run' metadata record; see docs/mcap-layout.md)")
    log_fs = run.fs
    if fs is not None and log_fs is not None and abs(fs - log_fs) > 1e-9 * log_fs:
        raise DatasetError("fs", f"the log was recorded at {log_fs:g} Hz, not the stated {fs:g} Hz")
    rate = fs if fs is not None else log_fs
    if rate is None:
        raise DatasetError("fs", "the log does not record its sample rate; give fs")
    return from_recording(run.columns, rate, axis=axis, name=name, meta={"run": run.run_id})


def load_file(data: bytes, *, filename: str, fs: float | None, name: str = "", axis: str = "x") -> Dataset:
    """Pick the parser from the file's content (MCAP magic) or name."""
    if data[:8] == b"\x89MCAP0\r\n" or filename.lower().endswith(".mcap"):
        return from_mcap(data, fs, axis=axis, name=name or filename)
    if fs is None:
        raise DatasetError("fs", "a CSV file does not say its sample rate; give fs in Hz")
    return from_csv(data, fs, name=name or filename)
