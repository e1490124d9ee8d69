"""The binary sample-frame codec (services/bus/frames.py)."""

import struct

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from services.bus import frames

column_names = st.text(st.characters(min_codepoint=33, max_codepoint=126), min_size=1, max_size=12)


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, 40).flatmap(lambda n: st.dictionaries(column_names, arrays(np.float64, n), min_size=1, max_size=5)),
    st.integers(0, 2**63),
    st.dictionaries(st.sampled_from(["loop", "final", "note"]), st.one_of(st.booleans(), st.integers(-5, 5), st.text(max_size=5))),
)
def test_round_trip_is_bit_exact(columns, start_index, header):
    data = frames.encode(columns, start_index=start_index, header=header)
    frame = frames.decode(data)
    assert frame.start_index == start_index
    assert frame.header == header
    assert list(frame.columns) == list(columns)
    for name, values in columns.items():
        # Bit for bit, NaN payloads included: compare the raw bytes.
        assert frame.columns[name].tobytes() == np.asarray(values, dtype="<f8").tobytes()


def test_layout_is_as_documented():
    data = frames.encode({"x.command": np.array([1.0, 2.0])}, start_index=7, header={"loop": "ab"})
    magic, version, n_columns, n_samples, header_length, start = struct.unpack_from("<4sHHIIQ", data)
    assert (magic, version, n_columns, n_samples, start) == (b"PZLF", 1, 1, 2, 7)
    offset = 24 + header_length + (-(24 + header_length)) % 8
    assert offset % 8 == 0
    assert np.frombuffer(data, "<f8", offset=offset).tolist() == [1.0, 2.0]
    assert len(data) == offset + 16


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda b: b"XXXX" + b[4:], "magic"),
        (lambda b: b[:4] + struct.pack("<H", 9) + b[6:], "version"),
        (lambda b: b[:-8], "announces"),
        (lambda b: b[:10], "shorter|announces"),
    ],
)
def test_bad_frames_are_refused_with_the_reason(mutate, message):
    data = frames.encode({"x.command": np.zeros(3)})
    with pytest.raises(frames.FrameError, match=message):
        frames.decode(mutate(data))


def test_unequal_columns_are_refused():
    with pytest.raises(frames.FrameError, match="y.command"):
        frames.encode({"x.command": np.zeros(3), "y.command": np.zeros(2)})


def test_concatenate_checks_for_gaps():
    a = frames.decode(frames.encode({"c": np.arange(3.0)}, start_index=0))
    b = frames.decode(frames.encode({"c": np.arange(3.0, 5.0)}, start_index=3))
    assert frames.concatenate([b, a])["c"].tolist() == [0, 1, 2, 3, 4]
    c = frames.decode(frames.encode({"c": np.arange(2.0)}, start_index=9))
    with pytest.raises(frames.FrameError, match="gap"):
        frames.concatenate([a, c])
