"""Parametrised generators of the plant zoo's axes: a member's recipe + a fixed seed → numbers.

A :class:`MemberSpec` says which classes a zoo member combines (hysteresis family,
driver order and delay, flexure, creep, offset, stroke); :func:`generate_axis` draws one
axis's numbers from ``numpy.random.default_rng([spec.seed, axis_index])`` in a fixed
order, so each axis has its own numbers and they never change unless this file does
(tests/unit/test_plant_zoo.py pins a few printed values).

The families are written from their physics (see :mod:`piezolab.plants._zoo_kernels`),
with ranges chosen so that every member is physically plausible: major loops that rise
monotonically (Coleman–Hodgdon / Duhem: f'/2 < g < f', so a reversal never runs
backwards; Bouc–Wen: γ ≥ 0 and A < 1/2, so dη/dv < 1 on every branch), loop widths of
5–15 % of the stroke, creep of a few percent. Units: the hysteresis input v is in volts
(the driver's DC gain is ~1); each axis's output is scaled afterwards so that the
quasi-static response at 10 V (creep settled) is the axis's ``stroke_um``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import _zoo_kernels as Z
from .zoo_linear import Section

FAMILIES = ("pi-sym", "pi-asym", "rate-pi", "preisach", "kp", "duhem", "coleman-hodgdon", "bw-sym", "bw-asym")


@dataclass(frozen=True)
class MemberSpec:
    """The recipe of one zoo member (both axes are drawn from it with their own numbers)."""

    name: str
    seed: int
    family: str  # one of FAMILIES
    n_operators: int = 0  # plays (PI), grid levels (Preisach, KP); unused otherwise
    output_poly: int = 1  # degree of the output polynomial (1: none, 2: quadratic, 3: cubic)
    driver_order: int = 1
    delay: int = 0  # samples of pure delay before the driver
    flexure_hz: float = 2000.0  # nominal resonance
    flexure_zeta: float = 0.7  # nominal damping ratio
    creep_tau_s: tuple[float, ...] = ()  # nominal creep time constants
    offset_um: tuple[float, float] = (1.0, 4.0)
    stroke_um: tuple[float, float] = (30.0, 50.0)

    def __post_init__(self) -> None:
        if self.family not in FAMILIES:
            raise ValueError(f"{self.name}: family must be one of {FAMILIES}, got {self.family!r}")
        if not 1 <= self.driver_order <= 3:
            raise ValueError(f"{self.name}: driver_order must be 1–3, got {self.driver_order}")
        if not 0 <= self.delay <= 3:
            raise ValueError(f"{self.name}: delay must be 0–3 samples, got {self.delay}")
        if len(self.creep_tau_s) > Z.MAX_CREEP:
            raise ValueError(f"{self.name}: at most {Z.MAX_CREEP} creep terms, got {len(self.creep_tau_s)}")
        if self.output_poly not in (1, 2, 3):
            raise ValueError(f"{self.name}: output_poly must be 1, 2 or 3, got {self.output_poly}")


@dataclass(frozen=True)
class Hysteresis:
    """One axis's hysteresis numbers in the kernel's terms, before output scaling."""

    kind: int
    linear: float  # w0
    scalars: dict[int, float] = field(default_factory=dict)  # params column → value
    first: np.ndarray = field(default_factory=lambda: np.zeros(0))  # r⁺ or α per operator
    second: np.ndarray = field(default_factory=lambda: np.zeros(0))  # r⁻ or β per operator
    weight: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rest: np.ndarray = field(default_factory=lambda: np.zeros(0))  # smooth hysterons' rest value
    #   or, for relays, their order by β (as floats)
    poly_shape: tuple[float, float, float] = (1.0, 0.0, 0.0)  # c1, c2, c3 of P(x), P(1) = 1


@dataclass(frozen=True)
class ZooAxis:
    """Everything that defines one zoo axis (all numbers drawn by :func:`generate_axis`)."""

    hysteresis: Hysteresis
    driver: tuple[Section, ...]
    driver_gain: float
    delay: int
    flexure: Section
    creep_tau_s: tuple[float, ...]
    creep_fraction: tuple[float, ...]
    sensor_gain: float
    offset_um: float
    noise_um: float
    stroke_um: float


def _weights(raw: np.ndarray, total: float) -> np.ndarray:
    return raw * (total / raw.sum())


def _monotone_poly(rng: np.random.Generator, degree: int) -> tuple[float, float, float]:
    """c1 x + c2 x² + c3 x³ with c1 + c2 + c3 = 1, increasing on the stroke (x in −0.1…1.4)."""
    if degree == 1:
        return (1.0, 0.0, 0.0)
    x = np.linspace(-0.1, 1.4, 151)
    while True:
        c2 = rng.uniform(-0.2, 0.2)
        c3 = rng.uniform(-0.12, 0.12) if degree == 3 else 0.0
        c1 = 1.0 - c2 - c3
        if np.all(c1 + 2 * c2 * x + 3 * c3 * x * x > 0.3):
            return (c1, c2, c3)


def _plays(rng: np.random.Generator, n: int, asymmetric: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    r_max = rng.uniform(3.0, 5.0)
    exponent = rng.uniform(1.0, 1.4)
    r = r_max * (np.arange(1, n + 1) / n) ** exponent
    decay = rng.uniform(2.0, 4.0)
    linear = rng.uniform(0.35, 0.6)
    weight = _weights(rng.uniform(0.6, 1.4, n) * np.exp(-r / decay), 1.0 - linear)
    if asymmetric:
        a = rng.uniform(0.2, 0.4) * (1.0 if rng.uniform() < 0.5 else -1.0)
        return r * (1.0 + a), r * (1.0 - a), weight, linear
    return r, r.copy(), weight, linear


def _grid(rng: np.random.Generator, levels: int, top: float, linear_range: tuple[float, float], swing: float):
    """(α, β, μ, w0) of the hysterons on a ``levels`` grid over 0…top, α > β, Gaussian density.

    A hysteron's output swings by ``swing`` (relay 0…1: 1, tanh hysteron: 2); μ sums to
    (1 − w0)·10 V / swing, so the hysterons carry the fraction 1 − w0 of the 10 V output.
    """
    t = top * (np.arange(levels) + 0.5) / levels
    upper, lower = np.tril_indices(levels, -1)
    alpha, beta = t[upper], t[lower]
    w0, sw = rng.uniform(0.8, 2.0), rng.uniform(0.6, 1.2)
    c0, sc = rng.uniform(3.5, 6.5), rng.uniform(3.0, 5.0)
    width, middle = alpha - beta, 0.5 * (alpha + beta)
    density = np.exp(-((width - w0) ** 2) / (2 * sw * sw)) * np.exp(-((middle - c0) ** 2) / (2 * sc * sc))
    linear = rng.uniform(*linear_range)
    return alpha, beta, _weights(density, (1.0 - linear) * 10.0 / swing), linear


def _smooth_ridge(x: float) -> float:
    """The smooth hysterons' C¹ ridge (as in the kernel): −1, x(3 − x²)/2 on −1…1, +1."""
    return float(np.clip(0.5 * x * (3.0 - x * x), -1.0, 1.0)) if -1.0 < x < 1.0 else float(np.sign(x))


def _hysteresis(spec: MemberSpec, rng: np.random.Generator) -> Hysteresis:
    family, n = spec.family, spec.n_operators
    if family in ("pi-sym", "pi-asym", "rate-pi"):
        up, down, weight, linear = _plays(rng, n, asymmetric=family == "pi-asym")
        scalars = {}
        kind = Z.H_PLAY
        if family == "rate-pi":
            kind = Z.H_RATE_PLAY
            # the loop widens over ~3–100 Hz of a full-stroke sine (|v̇| up to ~3000 V/s); a
            # larger κ would push the widest plays past the input's swing and narrow it again
            scalars = {Z.P_KAPPA: rng.uniform(0.6, 0.8), Z.P_RHO: rng.uniform(2000.0, 3000.0)}
        return Hysteresis(kind, linear, scalars, up, down, weight, np.zeros(n), _monotone_poly(rng, spec.output_poly))
    if family == "preisach":
        alpha, beta, weight, linear = _grid(rng, n, 10.5, (0.4, 0.6), swing=1.0)
        # the kernel wants the relays sorted by α, their order by β, and μ on a 2⁻⁴⁰ grid
        by_alpha = np.lexsort((beta, alpha))
        alpha, beta = alpha[by_alpha], beta[by_alpha]
        weight = np.round(weight[by_alpha] * 2.0**40) / 2.0**40
        by_beta = np.argsort(beta, kind="stable").astype(np.float64)
        return Hysteresis(Z.H_RELAY, linear, {}, alpha, beta, weight, by_beta,
                          _monotone_poly(rng, spec.output_poly))
    if family == "kp":
        alpha, beta, weight, linear = _grid(rng, n, 10.0, (0.3, 0.5), swing=2.0)
        width = rng.uniform(0.5, 1.2)  # the ridge rises over v ± width
        rest = np.array([_smooth_ridge(-b / width) for b in beta])  # as if descended to v = 0
        return Hysteresis(Z.H_SMOOTH_HYSTERON, linear, {Z.P_WIDTH: width}, alpha, beta, weight, rest,
                          _monotone_poly(rng, spec.output_poly))
    if family in ("duhem", "coleman-hodgdon"):
        alpha_up = rng.uniform(0.25, 0.5)
        if family == "duhem":
            ratio = rng.uniform(0.6, 0.8) if rng.uniform() < 0.5 else rng.uniform(1.25, 1.6)
            alpha_dn = alpha_up * ratio
            f2, f3 = rng.uniform(-0.008, 0.008), rng.uniform(-0.0004, 0.0004)
            g0 = rng.uniform(0.66, 0.72)  # f' ∈ 0.72…1.28 on 0–10 V: f'/2 < g < f'
        else:
            alpha_dn, f2, f3 = alpha_up, 0.0, 0.0
            g0 = rng.uniform(0.55, 0.75)  # f' = 1
        scalars = {Z.P_ALPHA_UP: alpha_up, Z.P_ALPHA_DN: alpha_dn, Z.P_F1: 1.0, Z.P_F2: f2, Z.P_F3: f3,
                   Z.P_G0: g0, Z.P_G1: 0.0}
        return Hysteresis(Z.H_DUHEM, 0.0, scalars, poly_shape=_monotone_poly(rng, spec.output_poly))
    # Bouc–Wen: γ ≥ 0 and A ≤ 0.4 keep dη/dv ≤ 2βA/(β+γ) < 1 on every branch
    a = rng.uniform(0.25, 0.4)
    beta_up, gamma_up = rng.uniform(0.35, 0.7), rng.uniform(0.0, 0.25)
    if family == "bw-asym":
        beta_dn, gamma_dn = beta_up * rng.uniform(0.55, 0.8), rng.uniform(0.0, 0.25)
    else:
        beta_dn, gamma_dn = beta_up, gamma_up
    scalars = {Z.P_BW_A: a, Z.P_BW_BETA_UP: beta_up, Z.P_BW_GAMMA_UP: gamma_up,
               Z.P_BW_BETA_DN: beta_dn, Z.P_BW_GAMMA_DN: gamma_dn, Z.P_BW_D: 1.0}
    return Hysteresis(Z.H_BOUC_WEN, 0.0, scalars, poly_shape=_monotone_poly(rng, spec.output_poly))


def _driver(rng: np.random.Generator, order: int) -> tuple[Section, ...]:
    if order == 1:
        return (Section(rng.uniform(2500.0, 6000.0)),)
    pair = Section(rng.uniform(2000.0, 5000.0), rng.uniform(0.6, 0.9))
    if order == 2:
        return (pair,)
    return (Section(rng.uniform(3000.0, 8000.0)), pair)


def generate_axis(spec: MemberSpec, axis_index: int) -> ZooAxis:
    """Axis ``axis_index`` of member ``spec``: all its numbers, drawn in a fixed order."""
    rng = np.random.default_rng([spec.seed, axis_index])
    hysteresis = _hysteresis(spec, rng)
    driver = _driver(rng, spec.driver_order)
    driver_gain = rng.uniform(0.97, 1.03)
    flexure = Section(spec.flexure_hz * rng.uniform(0.9, 1.1),
                      float(np.clip(spec.flexure_zeta * rng.uniform(0.85, 1.15), 0.02, 0.95)))
    taus = tuple(float(np.clip(t * rng.uniform(0.8, 1.2), 0.01, 1.0)) for t in spec.creep_tau_s)
    fractions = tuple(rng.uniform(0.008, 0.02) for _ in spec.creep_tau_s)
    gain = rng.uniform(0.95, 1.05)
    offset = rng.uniform(*spec.offset_um)
    noise = rng.uniform(0.001, 0.005)
    stroke = rng.uniform(*spec.stroke_um)
    return ZooAxis(hysteresis, driver, driver_gain, spec.delay, flexure, taus, fractions, gain, offset, noise, stroke)


# --------------------------------------------------------------------------- members

ZOO_SPECS: tuple[MemberSpec, ...] = (
    MemberSpec("zoo-pi-sym", 101, "pi-sym", n_operators=10, driver_order=1, delay=0,
               flexure_hz=2000.0, flexure_zeta=0.7, offset_um=(1.0, 4.0), stroke_um=(25.0, 45.0)),
    MemberSpec("zoo-pi-asym", 102, "pi-asym", n_operators=12, output_poly=3, driver_order=2, delay=1,
               flexure_hz=3100.0, flexure_zeta=0.04, offset_um=(5.0, 9.0), stroke_um=(30.0, 50.0)),
    MemberSpec("zoo-preisach", 103, "preisach", n_operators=32, driver_order=1, delay=2,
               flexure_hz=1500.0, flexure_zeta=0.5, offset_um=(2.0, 6.0), stroke_um=(35.0, 60.0)),
    MemberSpec("zoo-kp", 104, "kp", n_operators=10, driver_order=3, delay=0,
               flexure_hz=1000.0, flexure_zeta=0.15, offset_um=(2.0, 6.0), stroke_um=(20.0, 40.0)),
    MemberSpec("zoo-duhem", 105, "duhem", driver_order=2, delay=2,
               flexure_hz=4000.0, flexure_zeta=0.2, offset_um=(3.0, 8.0), stroke_um=(40.0, 70.0)),
    MemberSpec("zoo-coleman-hodgdon", 106, "coleman-hodgdon", driver_order=1, delay=1,
               flexure_hz=800.0, flexure_zeta=0.3, offset_um=(1.0, 5.0), stroke_um=(15.0, 30.0)),
    MemberSpec("zoo-bw-asym", 107, "bw-asym", output_poly=2, driver_order=3, delay=1,
               flexure_hz=2500.0, flexure_zeta=0.08, offset_um=(3.0, 8.0), stroke_um=(40.0, 60.0)),
    MemberSpec("zoo-rate", 108, "rate-pi", n_operators=8, driver_order=2, delay=0,
               flexure_hz=3000.0, flexure_zeta=0.8, offset_um=(1.0, 4.0), stroke_um=(30.0, 50.0)),
    MemberSpec("zoo-creep", 109, "pi-sym", n_operators=8, driver_order=1, delay=3,
               flexure_hz=2200.0, flexure_zeta=0.9, creep_tau_s=(0.015, 0.15, 0.9),
               offset_um=(1.0, 4.0), stroke_um=(30.0, 50.0)),
    MemberSpec("zoo-resonant", 110, "bw-sym", driver_order=2, delay=3,
               flexure_hz=4500.0, flexure_zeta=0.025, offset_um=(4.0, 8.0), stroke_um=(25.0, 40.0)),
    MemberSpec("zoo-offset", 111, "kp", n_operators=8, output_poly=2, driver_order=3, delay=2,
               flexure_hz=600.0, flexure_zeta=0.3, offset_um=(15.0, 19.5), stroke_um=(30.0, 50.0)),
    MemberSpec("zoo-driver3", 112, "pi-sym", n_operators=6, output_poly=2, driver_order=3, delay=3,
               flexure_hz=1200.0, flexure_zeta=0.25, offset_um=(2.0, 6.0), stroke_um=(50.0, 80.0)),
    MemberSpec("zoo-everything", 113, "duhem", output_poly=1, driver_order=2, delay=1,
               flexure_hz=2200.0, flexure_zeta=0.03, creep_tau_s=(0.02, 1.0),
               offset_um=(10.0, 14.0), stroke_um=(35.0, 55.0)),
)

_FAMILY_TEXT = {
    "pi-sym": "symmetric PI ({n} plays{poly})",
    "pi-asym": "asymmetric PI ({n} plays, unequal thresholds{poly})",
    "rate-pi": "rate-dependent PI ({n} plays, thresholds growing with |v̇|{poly})",
    "preisach": "Preisach ({relays} relays on a {n}-level grid, Gaussian density{poly})",
    "kp": "smooth-hysteron KP ({relays} C¹-ridge hysterons on a {n}-level grid{poly})",
    "duhem": "asymmetric Duhem (α₊ ≠ α₋, cubic anhysteretic f{poly})",
    "coleman-hodgdon": "Coleman–Hodgdon (linear f, constant g{poly})",
    "bw-sym": "Bouc–Wen (symmetric{poly})",
    "bw-asym": "asymmetric Bouc–Wen (β, γ per direction{poly})",
}
_POLY_TEXT = {1: "", 2: ", quadratic output", 3: ", cubic output"}


def _pair(values, fmt: str) -> str:
    return "/".join(format(v, fmt) for v in values)


def describe_member(spec: MemberSpec, axes: list[ZooAxis]) -> str:
    """One line naming the member's classes and both axes' main numbers (x/y)."""
    n = spec.n_operators
    family = _FAMILY_TEXT[spec.family].format(n=n, relays=n * (n - 1) // 2, poly=_POLY_TEXT[spec.output_poly])
    order = {1: "1st", 2: "2nd", 3: "3rd"}[spec.driver_order]
    delay = f"{spec.delay} sample{'s' if spec.delay != 1 else ''} delay"
    flex_hz = _pair([a.flexure.freq_hz / 1000 for a in axes], ".2f")
    flex_z = _pair([a.flexure.zeta for a in axes], ".3f")
    slowest = _pair([min(sec.freq_hz for sec in a.driver) / 1000 for a in axes], ".1f")
    parts = [family, f"{order}-order driver (slowest pole {slowest} kHz), {delay}", f"flexure {flex_hz} kHz ζ {flex_z}"]
    if spec.creep_tau_s:
        taus = ", ".join(_pair([a.creep_tau_s[i] * 1000 for a in axes], ".0f") for i in range(len(spec.creep_tau_s)))
        total = _pair([100 * sum(a.creep_fraction) for a in axes], ".1f")
        parts.append(f"creep τ {taus} ms ({total} %)")
    parts.append(f"offset {_pair([a.offset_um for a in axes], '.1f')} µm")
    parts.append(f"noise {_pair([a.noise_um * 1000 for a in axes], '.1f')} nm")
    parts.append(f"stroke {_pair([a.stroke_um for a in axes], '.0f')} µm")
    return " · ".join(parts)


def spec_by_name(name: str) -> MemberSpec:
    for spec in ZOO_SPECS:
        if spec.name == name:
            return spec
    raise ValueError(f"unknown zoo member {name!r}")


def _check_specs() -> None:
    names = [s.name for s in ZOO_SPECS]
    if len(set(names)) != len(names):
        raise ValueError("zoo member names must be unique")
    for spec in ZOO_SPECS:
        if spec.family == "preisach" and spec.n_operators * (spec.n_operators - 1) // 2 > Z.MAX_HYSTERONS:
            raise ValueError(f"{spec.name}: too many relays")
        if spec.family in ("pi-sym", "pi-asym", "rate-pi") and spec.n_operators > Z.MAX_HYSTERONS:
            raise ValueError(f"{spec.name}: too many plays")


_check_specs()
