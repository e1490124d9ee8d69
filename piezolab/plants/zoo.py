"""The plant zoo: piezo-like simulated stages of other forms than the reference plants.

Every member is a two-axis plant (``x``, ``y``) selectable by name like ``xt-stage``
(``make_plant("zoo-duhem")``, ``piezolab up --plant zoo-duhem``). Per axis::

    u → DAC → delay → driver → v → hysteresis → h → + creep → q → flexure → y (position)
      → y_true = gain·y + offset (``<axis>.sensor_true``) → + noise → 16-bit ADC (``<axis>.measured``)

The structure and the hysteresis families are in :mod:`piezolab.plants._zoo_kernels`,
the linear parts' discretisation in :mod:`piezolab.plants.zoo_linear`, the members'
recipes and their per-axis numbers in :mod:`piezolab.plants.zoo_generator`. This
module turns a recipe into a :class:`~piezolab.plants.base.Plant`:

- each axis's hysteresis output is scaled so that its quasi-static response at 10 V
  (creep settled) is the axis's stroke;
- the sensor range is chosen from a noise-free probe run (:func:`range_probe`: slow
  triangle, long 0↔10 V steps, 0↔10 V pulses of 1–6 samples, two decaying chirps): it
  starts at 0 (or below the lowest reading, if ringing undershoots) and ends ≥ 5 % of the
  span above the highest reading, rounded up to 5 µm; the ADC is 16 bit over that range;
- the rated stroke (``output_range``, where references must stay) is what every axis
  reaches quasi-statically, 5 % of the stroke in from each end.

The zoo shares no code with ``piezolab.models`` / ``piezolab.identify`` (a shared routine
would hide a shared bug): it is written from the physics, the models from the
estimators' side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import numpy as np

from . import _zoo_kernels as Z
from .base import FS, Plant, PlantRecord
from .zoo_generator import ZOO_SPECS, MemberSpec, ZooAxis, describe_member, generate_axis
from .zoo_linear import discrete_cascade

ZOO_AXES = ("x", "y")
RANGE_STEP_UM = 5.0
QUASI_STATIC_SAMPLES = 30000  # a 1 s ramp 0 → 10 V: the rate-dependent family's rate term is < 1 %


@dataclass(frozen=True)
class ZooMember:
    """A zoo member's numbers, ready to run: per-axis parameters, kernel params, ranges."""

    spec: MemberSpec
    axes: tuple[ZooAxis, ...]
    params: np.ndarray  # (2, Z.N_PARAMS)
    sensor_range: tuple[float, float]
    output_range: tuple[float, float]
    description: str


def _hysteresis_columns(row: np.ndarray, axis: ZooAxis) -> None:
    h = axis.hysteresis
    m = Z.MAX_HYSTERONS
    n = len(h.first)
    row[Z.P_KIND], row[Z.P_N], row[Z.P_LINEAR] = h.kind, n, h.linear
    row[Z.P_POLY1], row[Z.P_POLY2], row[Z.P_POLY3] = 1.0, 0.0, 0.0
    for column, value in h.scalars.items():
        row[column] = value
    row[Z.P_OP : Z.P_OP + n] = h.first
    row[Z.P_OP + m : Z.P_OP + m + n] = h.second
    row[Z.P_OP + 2 * m : Z.P_OP + 2 * m + n] = h.weight
    row[Z.P_OP + 3 * m : Z.P_OP + 3 * m + n] = h.rest
    if h.kind == Z.H_RELAY:
        row[Z.P_OP + 4 * m : Z.P_OP + 4 * m + n] = np.sort(h.second)


def _scale_output(row: np.ndarray, axis: ZooAxis) -> None:
    """Output polynomial: h = stroke_h · P(s / s10), s10 the raw quasi-static s at 10 V."""
    v10 = 10.0 * axis.driver_gain
    ramp = np.linspace(0.0, v10, QUASI_STATIC_SAMPLES)
    s10 = float(Z.hysteresis_path(ramp, row)[-1])
    if not s10 > 0.0:
        raise ValueError(f"zoo axis with non-positive quasi-static output at 10 V ({s10})")
    stroke_h = axis.stroke_um / (1.0 + sum(axis.creep_fraction))
    c1, c2, c3 = axis.hysteresis.poly_shape
    row[Z.P_POLY1] = stroke_h * c1 / s10
    row[Z.P_POLY2] = stroke_h * c2 / s10**2
    row[Z.P_POLY3] = stroke_h * c3 / s10**3


def _params_row(axis: ZooAxis) -> np.ndarray:
    ts = 1.0 / FS
    row = np.zeros(Z.N_PARAMS)
    row[Z.P_FS] = FS
    _hysteresis_columns(row, axis)
    _scale_output(row, axis)
    phi, gamma, c = discrete_cascade(axis.driver, ts, axis.driver_gain)
    n = phi.shape[0]
    drv_a = np.zeros((3, 3))
    drv_a[:n, :n] = phi
    row[Z.P_DRV_A : Z.P_DRV_A + 9] = drv_a.ravel()
    row[Z.P_DRV_B : Z.P_DRV_B + n] = gamma
    row[Z.P_DRV_C : Z.P_DRV_C + n] = c
    row[Z.P_DELAY] = axis.delay
    phi, gamma, c = discrete_cascade((axis.flexure,), ts, 1.0)
    row[Z.P_FLX_A : Z.P_FLX_A + 4] = phi.ravel()
    row[Z.P_FLX_B : Z.P_FLX_B + 2] = gamma
    row[Z.P_FLX_C : Z.P_FLX_C + 2] = c
    row[Z.P_N_CREEP] = len(axis.creep_tau_s)
    for i, (tau, fraction) in enumerate(zip(axis.creep_tau_s, axis.creep_fraction)):
        row[Z.P_CREEP_A + i] = math.exp(-ts / tau)
        row[Z.P_CREEP_B + i] = -fraction * math.expm1(-ts / tau)
    row[Z.P_GAIN], row[Z.P_OFFSET], row[Z.P_NOISE] = axis.sensor_gain, axis.offset_um, axis.noise_um
    return row


def _down_chirp(amplitude: float, f0: float, alpha: float, beta: float, offset: float, n: int, fs: float) -> np.ndarray:
    """A e^(−αk) [sin φ(k) + 1] + offset with f(k) = f0 e^(−βk), φ(k) = 2π/fs Σ_{j<k} f(j)."""
    k = np.arange(n)
    phase = 2 * np.pi / fs * np.concatenate([[0.0], np.cumsum(f0 * np.exp(-beta * k[:-1]))])
    return amplitude * np.exp(-alpha * k) * (np.sin(phase) + 1.0) + offset


def range_probe(fs: float = FS) -> np.ndarray:
    """The commands (V, one column) the sensor range is chosen on (see the module docstring).

    A slow 0→10→0 V triangle, 0↔10 V steps held 3 s / 0.5 s, 0→10→0 V and 10→0→10 V
    pulses of 1–6 samples, and two decaying down-chirps of the identification records'
    kind (3 V from 800 Hz, 2.5 V from 300 Hz, starting from rest), which pass the
    resonances below 1 kHz.
    """
    n_ramp = int(0.2 * fs)
    up = np.linspace(0.0, 10.0, n_ramp)
    parts = [up, up[::-1], np.full(int(3.0 * fs), 10.0), np.zeros(int(0.5 * fs))]
    for width in range(1, 7):
        parts += [np.full(width, 10.0), np.zeros(int(0.01 * fs))]
    parts += [np.full(int(0.5 * fs), 10.0)]
    for width in range(1, 7):
        parts += [np.zeros(width), np.full(int(0.01 * fs), 10.0)]
    parts += [np.zeros(int(0.2 * fs))]
    parts += [_down_chirp(3.0, 800.0, 0.0003, 0.0006, 1.1, 4000, fs), np.zeros(int(0.1 * fs))]
    parts += [_down_chirp(2.5, 300.0, 0.0006, 0.0003, 1.1, 5000, fs), np.zeros(int(0.1 * fs))]
    return np.concatenate(parts)


def run_noise_free(params: np.ndarray, u: np.ndarray) -> dict[str, np.ndarray]:
    """Columns ``<signal>`` → (n, n_axes) of a noise-free run from rest, ADC out of the way."""
    params = params.copy()
    params[:, Z.P_NOISE] = 0.0
    params[:, Z.P_ADC_LOW] = -1e6
    params[:, Z.P_ADC_LSB] = 2e6 / 65536.0
    na = params.shape[0]
    state = np.zeros((na, Z.N_STATE))
    for j in range(na):
        Z.hysteresis_rest(params[j], state[j])
        state[j, Z.S_TRUE] = params[j, Z.P_OFFSET]
    u = np.ascontiguousarray(u, dtype=np.float64)
    out = np.empty((Z.N_SIGNALS * na, u.shape[0]))
    noise = np.zeros((na, u.shape[0] + 1))
    Z.zoo_run(u, params, state, noise, 0, out, np.zeros(na, np.int64), np.zeros(na, np.int64))
    names = ("command", "applied", "measured", "position", "drive", "hysteresis", "creep", "sensor_true")
    return {name: out[i * na : (i + 1) * na].T for i, name in enumerate(names)}


@cache
def build_member(name: str) -> ZooMember:
    """The member ``name``'s numbers and ranges (computed once per process, deterministic)."""
    spec = next((s for s in ZOO_SPECS if s.name == name), None)
    if spec is None:
        raise ValueError(f"unknown zoo member {name!r}; members: {', '.join(s.name for s in ZOO_SPECS)}")
    axes = tuple(generate_axis(spec, j) for j in range(len(ZOO_AXES)))
    params = np.stack([_params_row(a) for a in axes])
    probe = range_probe()
    columns = run_noise_free(params, np.repeat(probe[:, None], len(axes), axis=1))
    true = columns["sensor_true"]
    if not np.all(np.isfinite(true)):
        raise ValueError(f"{name}: the noise-free probe run is not finite")
    low_reading, high_reading = float(true.min()), float(true.max())
    span = high_reading - min(low_reading, 0.0)
    low = 0.0 if low_reading > 0.02 * span else -RANGE_STEP_UM * math.ceil((0.05 * span - low_reading) / RANGE_STEP_UM)
    high = RANGE_STEP_UM * math.ceil((high_reading + 0.05 * span) / RANGE_STEP_UM)
    params[:, Z.P_ADC_LOW] = low
    params[:, Z.P_ADC_LSB] = (high - low) / 65536.0
    # quasi-static reach: the slow triangle's top (creep not settled there: conservative)
    n_ramp = int(0.2 * FS)
    reach = true[n_ramp - 1]
    margin = [0.05 * a.sensor_gain * a.stroke_um for a in axes]
    out_low = max(a.offset_um + m for a, m in zip(axes, margin))
    out_high = min(float(r) - m for r, m in zip(reach, margin))
    output_range = (math.ceil(out_low * 10) / 10, math.floor(out_high * 10) / 10)
    description = f"{describe_member(spec, list(axes))} · sensor {low:g}…{high:g} µm"
    return ZooMember(spec, axes, params, (low, high), output_range, description)


class ZooPlant(Plant):
    """A two-axis zoo member (see the module docstring); subclasses set :attr:`name`.

    Internal signals per axis: ``drive`` (driver output v, V), ``hysteresis`` (h, µm),
    ``creep`` (Σ c_i, µm), ``sensor_true`` (gain·position + offset, µm: the sensor's
    reading before noise and ADC). ``position`` is the true displacement y.
    """

    axes = ZOO_AXES
    internal_signals = ("drive", "hysteresis", "creep", "sensor_true")
    _meas_index = Z.S_MEAS

    def __init__(self, seed: int = 0) -> None:
        if not hasattr(type(self), "name"):
            raise TypeError("ZooPlant is the zoo members' base class; use make_plant(name) with a name of zoo_members()")
        member = build_member(self.name)
        self.member = member
        self.sensor_range = member.sensor_range
        self.output_range = member.output_range
        self.noise_std_um = max(a.noise_um for a in member.axes)
        self._params = member.params.copy()
        self._kernel = Z.zoo_run
        self._state = np.zeros((len(self.axes), Z.N_STATE))
        super().__init__(seed)

    @classmethod
    def describe(cls) -> str:
        """One line: the member's classes and both axes' main numbers (x/y)."""
        if not hasattr(cls, "name"):
            raise TypeError("ZooPlant is the zoo members' base class; describe a member (PLANTS[name].describe())")
        return build_member(cls.name).description

    @property
    def axis_parameters(self) -> dict[str, ZooAxis]:
        """The numbers of each axis (as generated; see :mod:`piezolab.plants.zoo_generator`)."""
        return dict(zip(self.axes, self.member.axes))

    def _rest_state(self) -> None:
        self._state[:] = 0.0
        for j in range(len(self.axes)):
            Z.hysteresis_rest(self._params[j], self._state[j])
            self._state[j, Z.S_TRUE] = self._params[j, Z.P_OFFSET]

    def _initial_measurement(self, draws: np.ndarray) -> None:
        for j in range(len(self.axes)):
            self._state[j, Z.S_MEAS] = Z.zoo_rest_measurement(self._params[j], float(draws[j]))

    def true_state(self) -> dict[str, dict[str, float]]:
        """Noise-free state at the current instant, per axis: position, drive, hysteresis, creep, sensor_true."""
        names = {"position": Z.S_Y, "drive": Z.S_V, "hysteresis": Z.S_H, "creep": Z.S_CREEP, "sensor_true": Z.S_TRUE}
        return {axis: {name: float(self._state[j, index]) for name, index in names.items()}
                for j, axis in enumerate(self.axes)}

    def __repr__(self) -> str:
        return f"{type(self).__name__}(seed={self.seed})"


def _class_name(member: str) -> str:
    return "".join(part.capitalize() for part in member.replace("-", " ").split())


ZOO_PLANTS: dict[str, type[ZooPlant]] = {
    spec.name: type(_class_name(spec.name), (ZooPlant,), {"name": spec.name, "__module__": __name__})
    for spec in ZOO_SPECS
}


def zoo_members() -> tuple[str, ...]:
    """Names of the two-axis zoo members, in catalogue order."""
    return tuple(ZOO_PLANTS)


def noise_floor_um(record: PlantRecord, axis: str) -> float:
    """max |measured − true sensor reading| of ``axis`` over ``record`` (µm).

    The true reading is ``<axis>.sensor_true`` where the plant has one (zoo members); the
    cc-zoo and the reference plants read the position directly (no gain, no offset), so
    there it is ``<axis>.position``.
    """
    measured = record.columns.get(f"{axis}.measured")
    if measured is None:
        known = sorted({name.split(".", 1)[0] for name in record.columns})
        raise ValueError(f"noise_floor_um: axis {axis!r} is not in the record (axes: {', '.join(known)})")
    true = record.columns.get(f"{axis}.sensor_true", record.columns.get(f"{axis}.position"))
    if true is None:
        raise ValueError(f"noise_floor_um: the record has neither {axis}.sensor_true nor {axis}.position")
    if record.n_samples == 0:
        raise ValueError("noise_floor_um: the record is empty")
    return float(np.max(np.abs(measured - true)))
