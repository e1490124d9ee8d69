"""The control service reads rows of a stored record from its .npz without the rest (runs/record)."""

import numpy as np
import pytest

from services.control.service import stored_rows


@pytest.mark.parametrize("save", [np.savez, np.savez_compressed])
def test_rows_of_a_stored_record_are_the_slices_of_its_columns(tmp_path, save):
    rng = np.random.default_rng(3)
    record = {"x__command": rng.normal(size=1000), "x__measured": rng.normal(size=1000),
              "x__reference": np.linspace(0.0, 1.0, 1000)}
    record["x__measured"][7] = np.nan
    path = tmp_path / "job.npz"
    save(path, **record)
    for start, rows in ((0, None), (0, 1000), (10, 90), (990, 100), (1000, 5), (2000, None)):
        columns, n_samples = stored_rows(path, start, rows)
        assert n_samples == 1000 and set(columns) == {"x.command", "x.measured", "x.reference"}
        for name, values in record.items():
            expected = values[start:None if rows is None else start + rows]
            assert columns[name.replace("__", ".")].tobytes() == expected.tobytes(), (name, start, rows)


def test_an_empty_record(tmp_path):
    path = tmp_path / "empty.npz"
    np.savez(path, x__command=np.zeros(0))
    columns, n_samples = stored_rows(path, 0, 10)
    assert n_samples == 0 and len(columns["x.command"]) == 0
