"""Datasets from arrays and CSV files: good files load, bad ones are refused naming the column."""

import io

import numpy as np
import pytest

from piezolab.datasets import DatasetError, make_dataset
from services.ident.datasets import from_csv, from_recording, load_file

FS = 30000.0


def _csv(columns: dict, delimiter=",") -> bytes:
    """A CSV written by plain numpy, as another lab's script would."""
    names = list(columns)
    buffer = io.StringIO()
    np.savetxt(buffer, np.column_stack([columns[n] for n in names]), delimiter=delimiter,
               header=delimiter.join(names), comments="", fmt="%.17g")
    return buffer.getvalue().encode()


def test_a_numpy_written_csv_loads_bit_exact():
    rng = np.random.default_rng(1)
    u, y = rng.uniform(0, 10, 500), rng.uniform(0, 50, 500)
    t = np.arange(500) / FS
    dataset = from_csv(_csv({"t": t, "u": u, "y": y}), FS, name="rig")
    assert dataset.u.tobytes() == u.tobytes() and dataset.y.tobytes() == y.tobytes()
    assert dataset.fs == FS and dataset.source == "csv" and dataset.name == "rig"
    assert from_csv(_csv({"k": np.arange(500), "u": u, "y": y}, delimiter=";"), FS).n_samples == 500


@pytest.mark.parametrize(
    "columns, field, words",
    [
        ({"u": np.ones(50)}, "y", "missing"),
        ({"u": [1.0] * 20 + [np.nan] * 30, "y": np.ones(50)}, "u", "row 20"),
        ({"t": np.r_[np.arange(25), np.arange(25)] / FS, "u": np.ones(50), "y": np.ones(50)}, "t", "increase"),
        ({"t": np.arange(50) / 10000.0, "u": np.ones(50), "y": np.ones(50)}, "t", "10000 Hz"),
        ({"t": np.r_[np.arange(40), np.arange(41, 51)] / FS, "u": np.ones(50), "y": np.ones(50)}, "t", "not uniform"),
    ],
)
def test_bad_csv_files_are_refused_naming_the_column(columns, field, words):
    with pytest.raises(DatasetError, match=words) as caught:
        from_csv(_csv(columns), FS)
    assert caught.value.field == field


def test_ragged_and_non_numeric_rows_are_refused_with_the_line():
    with pytest.raises(DatasetError, match="line 3 has 1 fields"):
        from_csv(b"u,y\n1,2\n3\n" + b"1,2\n" * 20, FS)
    with pytest.raises(DatasetError, match="line 2: 'abc'"):
        from_csv(b"u,y\nabc,2\n" + b"1,2\n" * 20, FS)


def test_lengths_must_match_and_fs_is_required_for_csv():
    with pytest.raises(DatasetError, match="equal lengths"):
        make_dataset(np.ones(20), np.ones(19), FS)
    with pytest.raises(DatasetError, match="fs"):
        load_file(_csv({"u": np.ones(20), "y": np.ones(20)}), filename="a.csv", fs=None)


def test_a_stage_recording_uses_the_applied_command():
    columns = {"x.command": np.full(20, 12.0), "x.applied": np.full(20, 10.0), "x.measured": np.full(20, 3.0)}
    dataset = from_recording(columns, FS)
    assert dataset.u.tolist() == [10.0] * 20
    with pytest.raises(DatasetError, match="y.applied"):
        from_recording(columns, FS, axis="y")


def test_a_piezolab_mcap_log_loads_as_a_dataset(tmp_path):
    from runlog.mcap_log import RunLog

    rng = np.random.default_rng(3)
    columns = {"x.command": rng.uniform(0, 12, 300), "x.applied": rng.uniform(0, 10, 300),
               "x.measured": rng.uniform(0, 50, 300)}
    path = tmp_path / "run.mcap"
    with RunLog(path, run_id="r1", spec={"kind": "identification"}, fs=FS) as log:
        log.write_columns(columns, 0)
    dataset = load_file(path.read_bytes(), filename="run.mcap", fs=None)
    assert dataset.u.tobytes() == columns["x.applied"].tobytes()
    assert dataset.y.tobytes() == columns["x.measured"].tobytes()
    assert dataset.fs == FS and dataset.source == "stage" and dataset.meta == {"run": "r1"}
    with pytest.raises(DatasetError, match="10000 Hz") as caught:
        load_file(path.read_bytes(), filename="run.mcap", fs=10000.0)
    assert caught.value.field == "fs"
    with pytest.raises(DatasetError, match="MCAP") as caught:
        load_file(b"\x89MCAP0\r\n" + b"garbage" * 10, filename="x.mcap", fs=None)
    assert caught.value.field == "file"
