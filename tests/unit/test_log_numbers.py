"""The run log's compiled number text (runlog/_numbers.py): every double reads back as itself."""

import json

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from runlog._numbers import WIDTH, format_indices, json_array, number_texts


def _texts(values):
    texts, lengths = number_texts(np.asarray(values, dtype=np.float64))
    return [bytes(row[:n]).decode() for row, n in zip(texts, lengths)], texts, lengths


def test_random_bit_patterns_round_trip_bit_for_bit():
    bits = np.random.default_rng(7).integers(0, 2 ** 64 - 1, size=300_000, dtype=np.uint64)
    values = bits.view(np.float64)
    values = values[np.isfinite(values)]
    texts, lengths = number_texts(values)
    back = np.array(json.loads(json_array(texts, lengths, 0, len(values))), dtype=np.float64)
    assert back.view(np.uint64).tolist() == values.view(np.uint64).tolist()
    assert lengths.max() <= WIDTH


@settings(max_examples=500, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False))
def test_any_finite_float_round_trips_and_is_at_most_one_digit_longer_than_repr(x):
    (text,), _, _ = _texts([x])
    assert float(text) == x and np.copysign(1.0, float(text)) == np.copysign(1.0, x)
    assert len(text.replace("e+", "e").replace(".0e", "e")) <= len(repr(x)) + 3  # same digits but for one


def test_the_extremes_and_the_non_finite_values():
    values = [0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, 1.0, 0.1, 1e21, 1e-7,
              123456789.0, 12345678901234567890.0, np.nan, np.inf, -np.inf]
    texts, _, _ = _texts(values)
    assert texts[-3:] == ["null", "1e999", "-1e999"]
    assert texts[:2] == ["0.0", "-0.0"] and texts[6] == "1.0" and texts[7] == "0.1"
    parsed = json.loads("[" + ",".join(texts) + "]")
    assert parsed[:12] == values[:12] and parsed[12] is None and parsed[13:] == [np.inf, -np.inf]


def test_padded_texts_are_valid_json_numbers_and_indices_are_decimal():
    _, texts, lengths = _texts([3.25, -1e-300])
    for row in texts:
        assert json.loads(b'{"value":' + bytes(row) + b"}")["value"] in (3.25, -1e-300)
    out = np.empty((3, 11), dtype=np.uint8)
    format_indices(9_999_999_998, out)
    assert [bytes(row).decode() for row in out] == ["9999999998 ", "9999999999 ", "10000000000"]
