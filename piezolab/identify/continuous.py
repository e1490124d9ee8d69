"""Continuous-time 2nd-order model of the ``cc-actuator``'s linear part (CC eq. 3 without F_h).

.. math::

    m\\ddot x + c\\dot x + k x = T u \\quad\\Longleftrightarrow\\quad
    G(s) = \\frac{X(s)}{U(s)} = \\frac{1}{(m/T)s^2 + (c/T)s + k/T}

Only the ratios m/T, c/T, k/T are identifiable from (u, x): :class:`SecondOrderActuator`
learns them (SI: kg/(N/V) = V·s²/m, V·s/m, V/m) and
:meth:`SecondOrderActuator.physical` turns them into m, c, k for a given T.

Fit, in two stages, on a record from rest (u in V, y in µm, sampled with a zero-order
hold on u, as the plant applies it):

1. **ARX / ZOH.** The ZOH discretisation of G is exactly
   y(k) = −a1 y(k−1) − a2 y(k−2) + b1 u(k−1) + b2 u(k−2); least squares gives the
   poles zᵢ, mapped back by sᵢ = ln(zᵢ)/Ts (natural frequency, damping), and the static
   gain (b1 + b2)/(1 + a1 + a2) = T/k. Equation error is biased by the sensor noise
   (the poles sit close to z = 1 at 30 kHz), so this is only the start for
2. **output error** (``method="oe"``, default): k/T, c/T, m/T (as logarithms) minimising
   Σ (y − ŷ)², ŷ the free-run ZOH simulation from rest (scipy ``least_squares``).

The excitation (:func:`identification_excitation`) is a random-phase multisine of the
signal library, 5 Hz – 3 kHz, 40 log-spaced tones, 5 V ± 3.5 V (1.5–8.5 V): inside the
0–10 V input range, it covers the static gain and the 503 Hz resonance, and the
resonant peaks (≈ 0.1–50 µm) stay inside the sensor's 0–60 µm (at ± 4.5 V the output dips
below 0 µm, the ADC clips and the fit is spoiled). One second (30 000 samples) is enough.

With friction the fit is a linear approximation of a nonlinear plant: on ``cc-actuator``
(seed 0) k/T comes out within 0.1 % (2.0008e5) but c/T 3.5× too large (43.7) and m/T
22 % too small (0.0157), with a 0.66 µm RMS free-run residual, because the many velocity
reversals of a broadband signal keep the LuGre bristles in pre-sliding, where they act
as an extra damper σ1 and spring σ0 (in parallel with c and k). Its free run on another
multisine (seed 1) is off by 0.67 µm RMS and 9.5 µm at worst, at sample 32: the record
starts with a 0 → 5 V step, which stiction holds back. On the friction-free actuator all
three are within 1e-5 (residual 2 nm, the sensor noise).

Which record the compound controller's model comes from:

* Both ``piezolab bench tracking`` (:func:`benchmarks.compound.identify_actuator`)
  and an identification run with method ``second_order``
  (:func:`piezolab.identify.procedure.identify`) fit this multisine as the actuator *with*
  friction plays it (a stage cannot switch its friction off, and the bench uses only what
  a run records), so they get the biased ratios above; the friction's linear share (σ1, σ0 in pre-sliding) then sits in the model
  and H is what is left. Measured (bench's compound experiment, seed 0, XT reference
  three times, third pass) with the friction-free model vs the one fitted on the record
  with friction:

      (seed 0)                 friction-free model         model fitted with friction
      k/T, c/T, m/T            2.0000e5, 12.600, 0.02000   2.0008e5, 43.67, 0.01566
      max error (µm)           0.0185                      0.0164
      max error without u3     0.0800                      0.0599
      γ                        0.00833                     0.00754
      ε (V, plant's friction)  0.245                       0.251
      radius √(α/γ)            32.0                        36.1

  The tracking figures do not get worse (the larger c/T of the feedforward
  pre-compensates part of the friction's damping) and the certificate moves by about
  10 % (γ depends on A and B through P, hence on the model).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import lfilter

from piezolab.identify._settings import Limit, check_record, validate_settings
from piezolab.models.second_order import SecondOrderModel, zoh_coefficients

__all__ = ["SecondOrderActuator", "identification_excitation", "zoh_coefficients"]

UM = 1e6  # µm per m


def identification_excitation(n_samples: int = 30000, seed: int = 0, fs: float = 30000.0) -> np.ndarray:
    """The multisine this module identifies from (V): 5 Hz–3 kHz, 40 tones, 5 ± 3.5 V."""
    from piezolab.signals import design

    params = {"f_min": 5.0, "f_max": 3000.0, "n_tones": 40, "amplitude": 3.5, "offset": 5.0,
              "seed": int(seed), "n_samples": int(n_samples)}
    return design("multisine", params, fs, value_range=(0.0, 10.0)).samples


class SecondOrderActuator:
    """Estimator of m/T, c/T, k/T of the actuator's linear part (scikit-learn shape).

    Settings (keyword-only): ``method`` ("oe" output error, or "arx" the ZOH-ARX
    estimate alone), ``max_nfev`` (evaluations of the output-error search), ``skip``
    (leading samples excluded from the cost, the record still simulated from rest).

    Learned: ``k_over_T_``, ``c_over_T_``, ``m_over_T_`` (SI), ``static_gain_um_per_v_``
    (T/k in µm/V), ``natural_frequency_hz_``, ``damping_ratio_``, ``arx_`` (the stage-1
    coefficients a1, a2, b1, b2), ``rms_residual_um_`` (free-run fit error), ``n_samples_``.
    """

    _limits = {"max_nfev": Limit("int", 1, 100_000), "skip": Limit("int", 0, 10_000_000)}
    _methods = ("oe", "arx")

    def __init__(self, *, method: str = "oe", max_nfev: int = 200, skip: int = 0) -> None:
        self.method = method
        self.max_nfev = max_nfev
        self.skip = skip

    def get_params(self) -> dict[str, Any]:
        return {"method": self.method, "max_nfev": self.max_nfev, "skip": self.skip}

    def __repr__(self) -> str:
        return f"SecondOrderActuator(method={self.method!r}, max_nfev={self.max_nfev}, skip={self.skip})"

    # ------------------------------------------------------------------ fit

    def fit(self, u, y, fs: float = 30000.0) -> "SecondOrderActuator":
        """Fit on a record from rest: ``u`` applied command (V), ``y`` measured output (µm)."""
        validate_settings(self, self._limits)
        if self.method not in self._methods:
            raise ValueError(f"SecondOrderActuator.method: must be one of {list(self._methods)}, got {self.method!r}")
        if not (isinstance(fs, int | float) and math.isfinite(fs) and fs > 0):
            raise ValueError(f"SecondOrderActuator.fit: fs must be a finite number > 0, got {fs!r}")
        u, y = check_record("SecondOrderActuator", u, y, min_samples=self.skip + 50)
        ts = 1.0 / fs
        theta = self._arx(u, y, ts)
        if self.method == "oe":
            theta = self._output_error(u, y, fs, theta)
        self.k_over_T_, self.c_over_T_, self.m_over_T_ = (float(v) for v in theta)
        self.static_gain_um_per_v_ = UM / self.k_over_T_
        wn = math.sqrt(self.k_over_T_ / self.m_over_T_)
        self.natural_frequency_hz_ = wn / (2 * math.pi)
        self.damping_ratio_ = self.c_over_T_ / (2.0 * math.sqrt(self.k_over_T_ * self.m_over_T_))
        self.rms_residual_um_ = float(np.sqrt(np.mean((y - self.simulate(u, fs))[self.skip:] ** 2)))
        self.n_samples_ = int(len(u))
        self.fs_ = float(fs)
        return self

    def _arx(self, u: np.ndarray, y: np.ndarray, ts: float) -> np.ndarray:
        phi = np.column_stack([-y[1:-1], -y[:-2], u[1:-1], u[:-2]])
        a1, a2, b1, b2 = np.linalg.lstsq(phi, y[2:], rcond=None)[0]
        self.arx_ = {"a1": float(a1), "a2": float(a2), "b1": float(b1), "b2": float(b2)}
        poles = np.roots([1.0, a1, a2]).astype(complex)
        s = np.log(poles) / ts
        wn2 = float(np.real(s[0] * s[1]))
        two_zeta_wn = float(-np.real(s[0] + s[1]))
        gain = (b1 + b2) / (1.0 + a1 + a2) / UM  # m/V = T/k
        if not (wn2 > 0 and two_zeta_wn > 0 and gain > 0):
            raise ValueError("SecondOrderActuator.fit: the ARX estimate is not a stable, positive-gain "
                             f"2nd-order system (wn² = {wn2:g}, 2ζwn = {two_zeta_wn:g}, gain = {gain:g} m/V); "
                             "is the record exciting enough?")
        k_over_t = 1.0 / gain
        return np.array([k_over_t, k_over_t * two_zeta_wn / wn2, k_over_t / wn2])

    def _output_error(self, u: np.ndarray, y: np.ndarray, fs: float, theta0: np.ndarray) -> np.ndarray:
        skip = self.skip

        def residual(log_theta: np.ndarray) -> np.ndarray:
            b, a = zoh_coefficients(*np.exp(log_theta), fs)
            return (lfilter(b, a, u) - y)[skip:]

        result = least_squares(residual, np.log(theta0), method="lm", max_nfev=self.max_nfev,
                               x_scale=1.0)
        return np.exp(result.x)

    # ------------------------------------------------------------------ use

    def _check_fitted(self) -> None:
        if not hasattr(self, "k_over_T_"):
            from piezolab.identify._settings import NotFittedError

            raise NotFittedError("This SecondOrderActuator is not fitted yet: call fit(u, y, fs) first")

    def fit_friction(self, records, fs: float | None = None) -> "SecondOrderActuator":
        """The Dahl length of what the fitted ratios leave unexplained in ``records`` ((u, y) pairs).

        :func:`piezolab.identify.friction.fit_friction_length`; sets ``friction_fit_`` (its
        :class:`~piezolab.identify.friction.FrictionFit`) and ``friction_length_um_`` (None
        when the records do not show a length: a broadband multisine alone does not).
        """
        from piezolab.identify.friction import fit_friction_length

        self._check_fitted()
        ratios = {"k_over_T": self.k_over_T_, "c_over_T": self.c_over_T_, "m_over_T": self.m_over_T_}
        self.friction_fit_ = fit_friction_length(ratios, records, self.fs_ if fs is None else float(fs))
        self.friction_length_um_ = self.friction_fit_.length_um
        return self

    def model(self, fitted_on: dict[str, Any] | None = None) -> SecondOrderModel:
        """The fitted ratios (and friction length, once :meth:`fit_friction` ran) as a
        serialisable :class:`~piezolab.models.second_order.SecondOrderModel`."""
        self._check_fitted()
        return SecondOrderModel(self.k_over_T_, self.c_over_T_, self.m_over_T_, self.fs_, fitted_on,
                                getattr(self, "friction_length_um_", None))

    def physical(self, T: float) -> dict[str, float]:
        """m (kg), c (N·s/m), k (N/m) for the actuator constant ``T`` (N/V)."""
        self._check_fitted()
        return {"m": self.m_over_T_ * T, "c": self.c_over_T_ * T, "k": self.k_over_T_ * T, "T": float(T)}

    def simulate(self, u, fs: float = 30000.0) -> np.ndarray:
        """Free-run output (µm) for the command path ``u`` (V) from rest."""
        self._check_fitted()
        b, a = zoh_coefficients(self.k_over_T_, self.c_over_T_, self.m_over_T_, fs)
        return lfilter(b, a, np.asarray(u, dtype=np.float64))

    def relative_errors(self, truth: dict[str, float]) -> dict[str, float]:
        """(estimate − truth)/truth of the ratios named in ``truth`` (a simulated plant's, for tests)."""
        self._check_fitted()
        return {name: getattr(self, name + "_") / value - 1.0 for name, value in truth.items()}
