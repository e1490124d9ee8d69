"""What the reference plants share: record type, DAC/ADC/noise rules, safe-state ramp.

PLANT.md fixes the converters of both plants:

- DAC: 16 bit over ±10 V, LSB = 20/65536 V, round to nearest, codes −32768…32767
  (top value 9.999695 V). Commands are first clamped to the rated input range 0–10 V;
  a clamped sample counts as saturated.
- Sensor: y + 2 nm white Gaussian noise (one draw per sample, in order, from the axis's
  seeded generator), then a 16-bit ADC over 0–60 µm, LSB = 60/65536 µm, codes 0…65535.

"Round to nearest" is ``floor(x / LSB + 0.5)`` everywhere (here and in the numba
kernels, so helpers and plants agree bit for bit). Both LSBs are exact binary fractions
(5·2⁻¹⁴ V and 15·2⁻¹⁴ µm), so ``code * LSB`` is exact.

:class:`Plant` holds the part of ``run()`` common to both plants; the numerics live in
:mod:`piezolab.plants._kernels`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

FS = 30000.0  # Hz, both plants
INPUT_RANGE = (0.0, 10.0)  # V, rated
DAC_RANGE = (-10.0, 10.0)  # V
DAC_BITS = 16
DAC_LSB = 20.0 / 65536.0  # V
DAC_CODE_MIN, DAC_CODE_MAX = -32768, 32767
SENSOR_RANGE = (0.0, 60.0)  # µm
ADC_BITS = 16
ADC_LSB = 60.0 / 65536.0  # µm
ADC_CODE_MIN, ADC_CODE_MAX = 0, 65535
OUTPUT_RANGE = (0.0, 50.0)  # µm, rated stroke
NOISE_STD_UM = 0.002  # 2 nm
SAFE_RATE_V_PER_S = 1000.0  # 1 V/ms

# Gaussian draws are taken from each axis's generator in blocks of this fixed size, so
# the sequence consumed never depends on how a waveform is cut into run() calls.
NOISE_BLOCK = 8192


@dataclass(frozen=True)
class KernelArrays:
    """A reference plant's kernel and the arrays it steps in place (:meth:`Plant.kernel_arrays`).

    ``kernel(u, params, state, noise, noise_pos, out, sat_call, sat_total) -> bad``;
    ``meas_index``: the column of ``state`` holding y_m(k).
    """

    kernel: object
    params: np.ndarray
    state: np.ndarray
    sat_call: np.ndarray
    sat_total: np.ndarray
    meas_index: int


@dataclass(frozen=True, slots=True)
class PlantRecord:
    """What one :meth:`Plant.run` call recorded.

    ``columns`` maps ``"<axis>.<signal>"`` to one float64 array of ``n_samples`` values;
    signals are ``command``, ``applied`` (V), ``measured``, ``position`` (µm) and the
    plant's ``internal_signals``. ``saturated`` counts, per axis, the samples of this call
    clamped to the rated input range.
    """

    columns: dict[str, np.ndarray]
    saturated: dict[str, int]
    n_samples: int


def clamp_input(u, input_range: tuple[float, float] = INPUT_RANGE) -> tuple[np.ndarray, np.ndarray]:
    """Clamp commands to the rated range: ``(clamped, saturated_mask)``."""
    u = np.asarray(u, dtype=np.float64)
    low, high = input_range
    return np.clip(u, low, high), (u < low) | (u > high)


def dac_code(u) -> np.ndarray:
    """16-bit DAC codes of voltages ``u`` (round to nearest, clipped to −32768…32767)."""
    code = np.floor(np.asarray(u, dtype=np.float64) / DAC_LSB + 0.5)
    return np.clip(code, DAC_CODE_MIN, DAC_CODE_MAX).astype(np.int32)


def quantise_dac(u) -> np.ndarray:
    """Voltages the DAC outputs for commands ``u`` (V): ``dac_code(u) · 20/65536``.

    The DAC alone: clamping to the rated 0–10 V range is :func:`clamp_input`, done first.
    """
    return dac_code(u) * DAC_LSB


def adc_code(y) -> np.ndarray:
    """16-bit ADC codes of positions ``y`` (µm) over 0–60 µm, clipped to 0…65535."""
    code = np.floor(np.asarray(y, dtype=np.float64) / ADC_LSB + 0.5)
    return np.clip(code, ADC_CODE_MIN, ADC_CODE_MAX).astype(np.int32)


def adc(y) -> np.ndarray:
    """Value the sensor ADC reports for positions ``y`` (µm), without noise."""
    return adc_code(y) * ADC_LSB


def safe_state_ramp(
    start_v, fs: float, rate_v_per_s: float = SAFE_RATE_V_PER_S, target: float = 0.0
) -> np.ndarray:
    """Commands that move the output from ``start_v`` to ``target`` at ``rate_v_per_s``.

    Sample i (i = 1…n) is ``start − sign·min(i·rate/fs, |start − target|)``, so the first
    sample is already one step below ``start`` and the last is exactly ``target``
    (n = ceil(|start − target| · fs / rate), at least 1). A scalar ``start_v`` gives
    shape (n,); an array of per-axis values gives (n, n_axes), each axis holding
    ``target`` once it arrives. PLANT.md: 1 V/ms.
    """
    if not (fs > 0 and rate_v_per_s > 0):
        raise ValueError(f"fs and rate_v_per_s must be > 0, got {fs!r}, {rate_v_per_s!r}")
    start = np.asarray(start_v, dtype=np.float64)
    if not np.all(np.isfinite(start)) or not math.isfinite(target):
        raise ValueError(f"safe_state_ramp needs finite values, got start={start_v!r}, target={target!r}")
    step = rate_v_per_s / fs
    distance = np.abs(start - target)
    n = max(1, int(np.ceil(np.max(distance, initial=0.0) / step - 1e-9)))
    travelled = np.arange(1, n + 1, dtype=np.float64) * step
    if start.ndim == 0:
        ramp = start - np.sign(start - target) * np.minimum(travelled, distance)
        ramp[travelled >= distance] = target
        return ramp
    travelled = travelled[:, None]
    ramp = start[None, :] - np.sign(start - target)[None, :] * np.minimum(travelled, distance[None, :])
    ramp[travelled >= distance[None, :]] = target
    return ramp


class Plant:
    """Common machinery of a sampled reference plant (see PLANT.md).

    Timing: the plant sits at an instant k. :meth:`measure` returns the measured output
    y_m(k) (its noise was drawn when instant k was reached, so repeated calls agree).
    :meth:`run` takes rows u(k), u(k+1), …; row j of the record holds the outputs at
    instant k+j (measured, position, internal signals — none depends on u(k+j), both plants
    having a delay of at least one sample) and the command u(k+j) applied at that instant,
    acting from then on; afterwards the plant sits at instant k+n. Hence a closed loop

        y = plant.measure(); u = controller(y); plant.run(u[None, :])

    reproduces ``plant.run(whole_u)`` bit for bit, noise included.

    Subclasses set the class attributes and ``_kernel``, ``_params``, ``_state`` and
    implement ``_rest_state`` and ``_initial_measurement``; the kernel signature is
    ``kernel(u, params, state, noise, noise_pos, out, sat_call, sat_total) -> bad``.
    """

    name: ClassVar[str]
    axes: ClassVar[tuple[str, ...]]
    internal_signals: ClassVar[tuple[str, ...]]
    fs: ClassVar[float] = FS
    input_range: ClassVar[tuple[float, float]] = INPUT_RANGE
    dac_range: ClassVar[tuple[float, float]] = DAC_RANGE
    dac_bits: ClassVar[int] = DAC_BITS
    sensor_range: ClassVar[tuple[float, float]] = SENSOR_RANGE
    adc_bits: ClassVar[int] = ADC_BITS
    output_range: ClassVar[tuple[float, float]] = OUTPUT_RANGE
    noise_std_um: ClassVar[float] = NOISE_STD_UM
    base_signals: ClassVar[tuple[str, ...]] = ("command", "applied", "measured", "position")

    def __init__(self, seed: int = 0) -> None:
        self.seed = int(seed)
        n_axes = len(self.axes)
        self._n_axes = n_axes
        signals = self.base_signals + self.internal_signals
        # Column order of the kernel's output: signal-major, then axis.
        self._column_names = tuple(f"{axis}.{signal}" for signal in signals for axis in self.axes)
        self._n_columns = len(self._column_names)
        self._sat_call = np.zeros(n_axes, dtype=np.int64)
        self._sat_total = np.zeros(n_axes, dtype=np.int64)
        self.reset()

    # -- state ---------------------------------------------------------------------

    @property
    def columns(self) -> tuple[str, ...]:
        """Names of the record's columns, ``"<axis>.<signal>"``."""
        return self._column_names

    @property
    def saturation_counts(self) -> dict[str, int]:
        """Samples clamped to the rated input range since the last :meth:`reset`, per axis."""
        return dict(zip(self.axes, self._sat_total.tolist()))

    def reset(self) -> None:
        """Back to rest (all past values 0, h = 0), noise generators re-seeded."""
        children = np.random.SeedSequence(self.seed).spawn(self._n_axes)
        self._generators = [np.random.Generator(np.random.PCG64(child)) for child in children]
        self._noise = np.empty((self._n_axes, 0))
        self._noise_pos = 0
        self._sat_total[:] = 0
        self._rest_state()
        # The measured value at instant 0 takes the first draw of each axis.
        self._ensure_noise(1)
        self._initial_measurement(self._noise[:, 0])
        self._noise_pos = 1

    def measure(self) -> np.ndarray:
        """Measured output y_m(k) at the current instant, µm, one value per axis."""
        return self._state[:, self._meas_index].copy()

    # -- for compiled loops that step the kernel in place ------------------------------

    def kernel_arrays(self) -> "KernelArrays":
        """The kernel and the arrays it steps in place (valid until the next :meth:`reset`).

        For compiled loops (``piezolab.control.compiled``) that call the kernel themselves
        inside a larger numba loop; they take their noise through :meth:`noise_ahead` and
        give back what they consumed through :attr:`noise_position`.
        """
        return KernelArrays(self._kernel, self._params, self._state, self._sat_call, self._sat_total, self._meas_index)

    def noise_ahead(self, n: int) -> tuple[np.ndarray, int]:
        """(the noise buffer, the column of the next draw), with at least ``n`` draws from there.

        A refill replaces the buffer (the next draw then sits at a new column): take both
        again after each call.
        """
        if self._noise_pos + n > self._noise.shape[1]:
            self._ensure_noise(n)
        return self._noise, self._noise_pos

    @property
    def noise_position(self) -> int:
        """The column of the next draw in :meth:`noise_ahead`'s buffer."""
        return self._noise_pos

    @noise_position.setter
    def noise_position(self, column: int) -> None:
        """After a compiled loop has consumed draws in place: the column of the next one."""
        if not 0 <= column <= self._noise.shape[1]:
            raise ValueError(f"noise_position: {column} is outside the noise buffer (0…{self._noise.shape[1]})")
        self._noise_pos = int(column)

    def _ensure_noise(self, n: int) -> None:
        """Make at least n unconsumed draws available per axis (fixed-size blocks)."""
        remaining = self._noise.shape[1] - self._noise_pos
        blocks = max(0, -(-(n - remaining) // NOISE_BLOCK))
        buffer = np.empty((self._n_axes, remaining + blocks * NOISE_BLOCK))
        buffer[:, :remaining] = self._noise[:, self._noise_pos :]
        for axis, generator in enumerate(self._generators):
            for b in range(blocks):
                start = remaining + b * NOISE_BLOCK
                generator.standard_normal(out=buffer[axis, start : start + NOISE_BLOCK])
        self._noise = buffer
        self._noise_pos = 0

    # -- running -------------------------------------------------------------------

    def run(self, u: np.ndarray) -> PlantRecord:
        """Apply the commands ``u`` (shape (n, n_axes), V) row by row from the current instant k.

        Row j of the record holds the outputs at instant k+j (measured, position, internal
        signals: none depends on u(k+j)) and the command u(k+j) applied at instant k+j,
        acting from then on; after the call the plant sits at instant k+n, so
        :meth:`measure` returns what row 0 of the next call will report.

        Each command is clamped to :attr:`input_range` (counted as saturated if it had to
        be) and quantised by the DAC; ``<axis>.applied`` is what the plant saw. A NaN or
        infinite command anywhere raises ValueError naming its sample and axis, and
        nothing of the block is applied (the kernel checks the whole block first).
        """
        u = np.ascontiguousarray(u, dtype=np.float64)
        if u.ndim != 2 or u.shape[1] != self._n_axes:
            raise ValueError(f"{self.name}: u must have shape (n, {self._n_axes}), got {u.shape}")
        n = u.shape[0]
        if self._noise_pos + n > self._noise.shape[1]:
            self._ensure_noise(n)
        out = np.empty((self._n_columns, n))
        bad = self._kernel(
            u, self._params, self._state, self._noise, self._noise_pos, out, self._sat_call, self._sat_total
        )
        if bad >= 0:
            row, axis = divmod(bad, self._n_axes)
            raise ValueError(
                f"{self.name}: command {self.axes[axis]}[{row}] = {u[row, axis]!r} is not finite "
                f"(sample {row}, axis {self.axes[axis]!r}); nothing applied"
            )
        self._noise_pos += n
        return PlantRecord(
            dict(zip(self._column_names, out)), dict(zip(self.axes, self._sat_call.tolist())), n
        )

    # -- subclass hooks ----------------------------------------------------------------

    _meas_index: ClassVar[int]

    def _rest_state(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _initial_measurement(self, draws: np.ndarray) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}(seed={self.seed})"
