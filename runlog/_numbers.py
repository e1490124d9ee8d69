"""float64 → JSON number text, compiled: the run log's per-value cost without a Python call per value.

Python's ``repr`` gives the shortest text that reads back as the same double, at ~0.3–1 µs
a value on this machine: a two-axis run with every column has 18 values per sample, so
``repr`` alone would cap the log at ~60,000 samples/s. These kernels write the text of a
whole array in one call (~0.1 µs a value).

The digits come from Grisu2 (Loitsch, "Printing floating-point numbers quickly and
accurately with integers", PLDI 2010): 64-bit integer arithmetic on the double's
boundaries scaled by a cached power of ten. Its text always reads back as the same double
(the property the log's layout promises: bit-for-bit round trip); it is the shortest such
text in ~99.9 % of cases and otherwise one digit longer. tests/unit/test_log_numbers.py
holds the round trip over random bit patterns, subnormals and the extremes.

Text forms (all JSON numbers): ``123.0``, ``0.0123``, ``1.5e-07``, ``-2.0e+300``; NaN is
``null`` and ±infinity ``±1e999`` (docs/mcap-layout.md).
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
from numba import njit

WIDTH = 24  # the longest text a value can take (sign, 17 digits, point, exponent)


def _cached_powers() -> tuple[np.ndarray, np.ndarray]:
    """10^(-348 + 8 i), i = 0…86, as (f, e) with f·2^e ≈ 10^p, 2^63 <= f < 2^64 (f rounded to nearest)."""
    significands, exponents = [], []
    for i in range(87):
        p = -348 + 8 * i
        value = Fraction(10) ** p
        e = value.numerator.bit_length() - value.denominator.bit_length() - 64
        while value / Fraction(2) ** e >= 2 ** 64:
            e += 1
        while value / Fraction(2) ** e < 2 ** 63:
            e -= 1
        f = round(value / Fraction(2) ** e)
        if f == 2 ** 64:
            f, e = 2 ** 63, e + 1
        significands.append(f)
        exponents.append(e)
    return np.array(significands, dtype=np.uint64), np.array(exponents, dtype=np.int64)


CACHED_F, CACHED_E = _cached_powers()
POW10 = np.array([10 ** i for i in range(20)], dtype=np.uint64)
_U32 = np.uint64(0xFFFFFFFF)
_HIDDEN = np.uint64(1 << 52)
_FRACTION = np.uint64((1 << 52) - 1)
_TOP = np.uint64(1 << 63)


@njit(cache=True, inline="always")
def _multiply(xf, xe, yf, ye):
    """(x·y) as a 64-bit significand rounded to nearest, and its exponent."""
    a, b = xf >> np.uint64(32), xf & _U32
    c, d = yf >> np.uint64(32), yf & _U32
    ac, bc, ad, bd = a * c, b * c, a * d, b * d
    middle = (bd >> np.uint64(32)) + (ad & _U32) + (bc & _U32) + np.uint64(1 << 31)
    return ac + (ad >> np.uint64(32)) + (bc >> np.uint64(32)) + (middle >> np.uint64(32)), xe + ye + 64


@njit(cache=True, inline="always")
def _round_weed(digits, n, delta, rest, ten_kappa, wp_w):
    """Move the last digit towards the true value while the text stays inside the boundaries."""
    while rest < wp_w and delta - rest >= ten_kappa and (rest + ten_kappa < wp_w or
                                                          wp_w - rest > rest + ten_kappa - wp_w):
        digits[n - 1] -= 1
        rest += ten_kappa


@njit(cache=True)
def _grisu2(bits, digits):
    """Digits of a positive finite double (its IEEE bits) into ``digits`` (uint8 0–9): returns (count, K),
    the value being digits·10^K."""
    biased = np.int64((bits >> np.uint64(52)) & np.uint64(0x7FF))
    fraction = bits & _FRACTION
    if biased != 0:
        f, e = fraction + _HIDDEN, biased - 1075
    else:
        f, e = fraction, np.int64(-1074)
    # boundaries m+ and m- (halfway to the neighbours), m+ normalised
    pf, pe = (f << np.uint64(1)) + np.uint64(1), e - 1
    while (pf & (_HIDDEN << np.uint64(1))) == 0:
        pf <<= np.uint64(1)
        pe -= 1
    pf <<= np.uint64(10)
    pe -= 10
    if f == _HIDDEN:
        mf, me = (f << np.uint64(2)) - np.uint64(1), e - 2
    else:
        mf, me = (f << np.uint64(1)) - np.uint64(1), e - 1
    mf <<= np.uint64(me - pe)
    # v normalised
    vf, ve = f, e
    while (vf & _TOP) == 0:
        vf <<= np.uint64(1)
        ve -= 1
    # the cached power c = 10^-K that brings m+'s exponent into [-60, -32]
    dk = (-61 - pe) * 0.30102999566398114 + 347.0
    k = np.int64(dk)
    if dk - k > 0.0:
        k += 1
    index = (k >> 3) + 1
    K = -(-348 + index * 8)
    cf, ce = CACHED_F[index], CACHED_E[index]
    wf, we = _multiply(vf, ve, cf, ce)
    upf, upe = _multiply(pf, pe, cf, ce)
    lof, _ = _multiply(mf, pe, cf, ce)
    lof += np.uint64(1)
    upf -= np.uint64(1)
    delta = upf - lof
    # digit generation (Loitsch's DigitGen)
    shift = np.uint64(-upe)
    one = np.uint64(1) << shift
    wp_w = upf - wf
    p1 = upf >> shift
    p2 = upf & (one - np.uint64(1))
    kappa = 1
    while kappa < 10 and p1 >= POW10[kappa]:
        kappa += 1
    n = 0
    while kappa > 0:
        power = POW10[kappa - 1]
        d = p1 // power
        p1 %= power
        if d != 0 or n != 0:
            digits[n] = d
            n += 1
        kappa -= 1
        rest = (p1 << shift) + p2
        if rest <= delta:
            K += kappa
            _round_weed(digits, n, delta, rest, POW10[kappa] << shift, wp_w)
            return n, K
    while True:
        p2 *= np.uint64(10)
        delta *= np.uint64(10)
        d = p2 >> shift
        if d != 0 or n != 0:
            digits[n] = d
            n += 1
        p2 &= one - np.uint64(1)
        kappa -= 1
        if p2 < delta:
            K += kappa
            scale = POW10[-kappa] if -kappa < 20 else np.uint64(0)
            _round_weed(digits, n, delta, p2, one, wp_w * scale)
            return n, K


@njit(cache=True, inline="always")
def _put(out, row, j, text):
    for c in text:
        out[row, j] = c
        j += 1
    return j


@njit(cache=True, nogil=True)
def format_numbers(values, out, lengths):
    """The JSON text of each value into row i of ``out`` ((n, WIDTH) uint8), spaces after it; its length in ``lengths``."""
    digits = np.zeros(20, dtype=np.uint8)
    all_bits = values.view(np.uint64)
    sign_bit = np.uint64(1 << 63)
    for i in range(values.shape[0]):
        x = values[i]
        bits = all_bits[i]
        for j in range(WIDTH):
            out[i, j] = 32
        if x != x:
            lengths[i] = _put(out, i, 0, b"null")
            continue
        j = 0
        if bits & sign_bit:
            out[i, 0] = 45  # '-'
            j = 1
            x = -x
            bits ^= sign_bit
        if x == np.inf:
            lengths[i] = _put(out, i, j, b"1e999")
            continue
        if x == 0.0:
            lengths[i] = _put(out, i, j, b"0.0")
            continue
        n, K = _grisu2(bits, digits)
        point = n + K  # the decimal point sits after this many digits
        if 0 < point <= 17:
            if K >= 0:  # an integer: digits, zeros, ".0"
                for m in range(n):
                    out[i, j] = 48 + digits[m]
                    j += 1
                for _ in range(K):
                    out[i, j] = 48
                    j += 1
                j = _put(out, i, j, b".0")
            else:
                for m in range(n):
                    if m == point:
                        out[i, j] = 46
                        j += 1
                    out[i, j] = 48 + digits[m]
                    j += 1
        elif -4 < point <= 0:
            j = _put(out, i, j, b"0.")
            for _ in range(-point):
                out[i, j] = 48
                j += 1
            for m in range(n):
                out[i, j] = 48 + digits[m]
                j += 1
        else:
            out[i, j] = 48 + digits[0]
            j += 1
            out[i, j] = 46
            j += 1
            if n == 1:
                out[i, j] = 48
                j += 1
            for m in range(1, n):
                out[i, j] = 48 + digits[m]
                j += 1
            exponent = point - 1
            out[i, j] = 101  # 'e'
            out[i, j + 1] = 45 if exponent < 0 else 43
            j += 2
            exponent = abs(exponent)
            if exponent >= 100:
                out[i, j] = 48 + exponent // 100
                j += 1
            out[i, j] = 48 + (exponent // 10) % 10
            out[i, j + 1] = 48 + exponent % 10
            j += 2
        lengths[i] = j


@njit(cache=True)
def join_numbers(texts, lengths, start, stop, dest):
    """Rows start…stop of :func:`format_numbers`' output joined with commas into ``dest``; returns the bytes written."""
    j = 0
    for i in range(start, stop):
        if i > start:
            dest[j] = 44
            j += 1
        for m in range(lengths[i]):
            dest[j] = texts[i, m]
            j += 1
    return j


@njit(cache=True)
def format_indices(k0, out):
    """k0, k0 + 1, … as decimal text into the rows of ``out`` ((n, width) uint8), left-aligned, spaces after."""
    width = out.shape[1]
    digits = np.zeros(20, dtype=np.uint8)
    for i in range(out.shape[0]):
        k = k0 + i
        n = 0
        while True:
            digits[n] = k % 10
            n += 1
            k //= 10
            if k == 0:
                break
        for j in range(width):
            out[i, j] = 48 + digits[n - 1 - j] if j < n else 32


@njit(cache=True, nogil=True)
def fill_records(rows, at, header, sequence, times, segments, constants, k_text, texts):
    """Write one topic's per-sample Message record into columns ``at…`` of every row of ``rows``.

    ``header``: the record's first 11 bytes (opcode, length, channel); then the sequence
    (uint32) and the log and publish times (both ``times[i]``, uint64); then the data, as
    ``segments`` rows (kind, a, b): kind 0 copies ``constants[a:a + b]``, kind 1 the first
    ``b`` bytes of the index text ``k_text[i]``, kind 2 the first ``b`` bytes of value text
    ``texts[a, i]`` (space-padded).
    """
    for i in range(rows.shape[0]):
        j = at
        for m in range(11):
            rows[i, j + m] = header[m]
        j += 11
        s = sequence[i]
        for m in range(4):
            rows[i, j + m] = (s >> (8 * m)) & 0xFF
        j += 4
        t = times[i]
        for m in range(8):
            byte = (t >> (8 * m)) & 0xFF
            rows[i, j + m] = byte
            rows[i, j + 8 + m] = byte
        j += 16
        for g in range(segments.shape[0]):
            kind, a, b = segments[g, 0], segments[g, 1], segments[g, 2]
            if kind == 0:
                for m in range(b):
                    rows[i, j + m] = constants[a + m]
            elif kind == 1:
                for m in range(b):
                    rows[i, j + m] = k_text[i, m]
            else:
                for m in range(b):
                    rows[i, j + m] = texts[a, i, m]
            j += b


def number_texts(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(texts, lengths): each value's JSON text, space-padded to :data:`WIDTH` bytes, and its length."""
    values = np.ascontiguousarray(values, dtype=np.float64)
    texts = np.empty((len(values), WIDTH), dtype=np.uint8)
    lengths = np.empty(len(values), dtype=np.int64)
    format_numbers(values, texts, lengths)
    return texts, lengths


def json_array(texts: np.ndarray, lengths: np.ndarray, start: int, stop: int) -> bytes:
    """``[v_start,…,v_stop-1]`` from :func:`number_texts`."""
    dest = np.empty(2 + int(lengths[start:stop].sum()) + max(0, stop - start - 1), dtype=np.uint8)
    dest[0] = 91
    n = join_numbers(texts, lengths, start, stop, dest[1:])
    dest[n + 1] = 93
    return dest[: n + 2].tobytes()
