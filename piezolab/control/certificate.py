"""Theorem 1 of Chen & Chen (CC §4): the ultimate bound of the compound loop's error state.

With u3 = −ŵᵀφ and H = w*ᵀφ + ξ (|ξ| ≤ ε along the trajectory, w* the ideal weights),
the closed loop is Ẋ = (A − BR⁻¹BᵀP)X + B(w̃ᵀφ + ξ), w̃ = w* − ŵ. For
V = XᵀPX + w̃ᵀw̃/r (eq. 24), using the Riccati equation AᵀP + PA − PBR⁻¹BᵀP + Q = 0
(erratum 1),

.. math::

    \\dot V = -X^T M X + 2X^TPB\\,\\varphi^T\\tilde w + 2X^TPB\\,\\xi
              + \\tfrac{2}{r}\\tilde w^T\\dot{\\tilde w},\\qquad M = Q + PBR^{-1}B^TP .

The cross term cancels only if dw̃/dt = −r XᵀPB φ; w* being constant, that is
**dŵ/dt = +r XᵀPB φ** (erratum 3: eq. 23 prints the minus sign, which instead doubles
the cross term to 4XᵀPBφᵀw̃, of either sign, and lets w̃ grow). Then
V̇ = −XᵀMX + 2XᵀPBξ ≤ −λmin(M)‖X‖² + 2XᵀPBξ, and with 2XᵀPBξ ≤ ηXᵀNX + ε²/η,
N = PBBᵀP,

.. math::

    \\dot V \\le -\\gamma\\|X\\|^2 + \\alpha,\\qquad \\gamma = \\lambda_{min}(M) - \\eta\\lambda_{max}(N),
    \\quad \\alpha = \\varepsilon^2/\\eta,

so V̇ < 0 whenever ‖X‖ > √(α/γ) (γ > 0 needs η < λmin(M)/λmax(N)). The radius is
smallest at η = λmin(M)/(2λmax(N)), where it is 2ε√λmax(N)/λmin(M) (PAPER-NOTES note 9).
Caveat: V̇ < 0 outside the ball means ‖X‖ cannot stay above the radius (and the
time-average of ‖X‖² tends to at most α/γ); a strict ultimate bound on ‖X‖ would come
from V's level sets and be larger. :func:`inside_bound` checks a trajectory.

The radius depends on the units of X (note 9): :func:`change_units` re-expresses the
same controller (same gains) in other units, e.g. SI, where it is vacuous.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_continuous_are
from scipy.optimize import minimize_scalar

from piezolab.identify.friction import disturbance_from_record, smoothing_window

__all__ = ["Certificate", "approximation_error", "certificate_for", "change_units",
           "disturbance_from_record", "inside_bound", "lyapunov", "minimum_radius", "radius_verdict",
           "record_certificate", "replay", "theorem1"]

STROKE_UM = 50.0


@dataclass(frozen=True)
class Certificate:
    """Theorem 1's numbers for one configured controller and approximation bound ε."""

    gamma: float  # λmin(M) − η λmax(N)
    eta: float
    alpha: float  # ε²/η
    epsilon: float  # V: bound of |H − w*ᵀφ|
    bound: float  # √(α/γ), in the units of ‖X‖
    below_stroke: bool  # bound below the stroke (same units): a statement about |e| at all
    units: str
    lambda_min_M: float
    lambda_max_N: float
    stroke: float  # the 50 µm stroke in the length unit of X
    explanation: str


def theorem1(A, B, Q, R, epsilon: float, *, eta: float | None = None, stroke: float = STROKE_UM,
             units: str = "X = [µm·ms, µm, µm/ms], u in V") -> Certificate:
    """γ, α and the radius √(α/γ) of Theorem 1 (η: the tightest one when None).

    ``stroke`` is the stage's stroke in the unit of X's position component: since
    ‖X‖ ≥ |e|, a radius below it bounds the position error by less than the stroke
    (``below_stroke``); above it the statement is true but says nothing (``vacuous``).
    Whether it says something about a run is :func:`radius_verdict`'s question.
    """
    A, B, Q, R = (np.atleast_2d(np.asarray(v, dtype=np.float64)) for v in (A, B, Q, R))
    if not (np.isfinite(epsilon) and epsilon >= 0):
        raise ValueError(f"theorem1.epsilon: must be a finite number >= 0, got {epsilon!r}")
    P = solve_continuous_are(A, B, Q, R)
    PB = P @ B
    M = Q + PB @ np.linalg.solve(R, PB.T)
    N = PB @ PB.T
    lam_m = float(np.linalg.eigvalsh(0.5 * (M + M.T)).min())
    lam_n = float(np.linalg.eigvalsh(0.5 * (N + N.T)).max())
    eta = lam_m / (2.0 * lam_n) if eta is None else float(eta)
    gamma = lam_m - eta * lam_n
    if not (eta > 0 and gamma > 0):
        raise ValueError(f"theorem1.eta: γ = λmin(M) − η λmax(N) must be > 0, i.e. 0 < η < "
                         f"{lam_m / lam_n:.6g}, got η = {eta!r}")
    alpha = epsilon ** 2 / eta
    bound = float(np.sqrt(alpha / gamma))
    below_stroke = bound < stroke
    verdict = "below the stroke" if below_stroke else "vacuous"
    text = (f"Theorem 1 ({units}): λmin(M) = {lam_m:.4g}, λmax(N) = {lam_n:.4g}, η = {eta:.4g} "
            f"(tightest: λmin(M)/(2λmax(N))), γ = {gamma:.4g} > 0, ε = {epsilon:.4g} V, "
            f"α = ε²/η = {alpha:.4g}; "
            f"V̇ < 0 whenever ‖X‖ > √(α/γ) = {bound:.4g}: outside that ball ‖X‖ (≥ |e|) decreases, "
            f"{bound:.4g} against the 50 µm stroke ({stroke:g} in these units): {verdict}.")
    return Certificate(gamma, eta, alpha, float(epsilon), bound, below_stroke, units, lam_m, lam_n,
                       float(stroke), text)


def change_units(A, B, Q, R, length_factor: float, time_factor: float):
    """(A′, B′, Q′, R′, D) of the same LQR problem in other units.

    A length worth 1 old unit is ``length_factor`` new units (µm → m: 1e-6), likewise
    time (ms → s: 1e-3). X′ = D X with D = diag(ab, a, a/b), t′ = b t, so
    A′ = D A D⁻¹/b, B′ = D B/b, Q′ = D⁻¹QD⁻¹/b, R′ = R/b; then P′ = D⁻¹PD⁻¹, the gains
    K′ = K D⁻¹ are the same controller, r and V are unchanged.
    """
    a, b = float(length_factor), float(time_factor)
    D = np.diag([a * b, a, a / b])
    Di = np.linalg.inv(D)
    return D @ A @ Di / b, D @ B / b, Di @ Q @ Di / b, np.atleast_2d(R) / b, D


def certificate_for(controller, epsilon: float, *, si: bool = False, eta: float | None = None) -> Certificate:
    """Theorem 1 for a :class:`~piezolab.control.compound.CompoundController` (its own units, or SI)."""
    tu = controller.time_unit_s
    A, B, Q, R = controller.A, controller.B, controller.Q, controller.R
    unit_name = {1e-3: "ms", 1.0: "s"}.get(tu, f"{tu:g} s")
    if not si:
        return theorem1(A, B, Q, R, epsilon, eta=eta,
                        units=f"X = [µm·{unit_name}, µm, µm/{unit_name}], u in V")
    A, B, Q, R, _ = change_units(A, B, Q, R, 1e-6, tu)
    return theorem1(A, B, Q, R, epsilon, eta=eta, stroke=STROKE_UM * 1e-6, units="SI: X = [m·s, m, m/s], u in V")


INFORMATIVE_RATIO = 10.0  # a radius within a decade of the observed error says something about the run


def minimum_radius(controller, epsilon: float) -> dict[str, float]:
    """Theorem 1's radius minimised over the time unit of X's norm (PAPER-NOTES note 9).

    ‖X‖ = ‖[∫e, e, ė]‖ mixes µm·s, µm and µm/s, so the radius √(α/γ) depends on the time
    unit chosen for it (0.1 ms: 2.8 µm; 1 ms: 32; SI: 2.9e10 for the same gains on
    ``cc-actuator``). Each choice gives a true statement about the same loop, and since the
    position component stays in µm every radius bounds |e| the same way: the smallest is
    the one to quote. Searched over time units 10⁻⁴–10⁴ × the controller's (a log grid, then
    a bounded refinement). Returns ``radius_min`` (µm), ``radius_min_time_unit_s`` and
    ``radius_at_controller_unit`` (the controller's own ``time_unit_s``).
    """
    tu = controller.time_unit_s
    A, B, Q, R = controller.A, controller.B, controller.Q, controller.R

    def radius(log10_factor: float) -> float:
        scaled = change_units(A, B, Q, R, 1.0, 10.0 ** log10_factor)[:4]
        return theorem1(*scaled, epsilon).bound

    grid = np.linspace(-4.0, 4.0, 81)
    values = [radius(g) for g in grid]
    best = int(np.argmin(values))
    lo, hi = grid[max(best - 1, 0)], grid[min(best + 1, len(grid) - 1)]
    refined = minimize_scalar(radius, bounds=(lo, hi), method="bounded", options={"xatol": 1e-4})
    log10_factor, value = (refined.x, refined.fun) if refined.fun < values[best] else (grid[best], values[best])
    return {"radius_min": float(value), "radius_min_time_unit_s": float(tu / 10.0 ** log10_factor),
            "radius_at_controller_unit": float(radius(0.0))}


def radius_verdict(radius_min: float, observed_max_err_um: float) -> dict[str, float | bool]:
    """The radius against what the run did: ``radius_over_error`` and ``informative``.

    ``informative`` is defined from that ratio: the radius is within ``INFORMATIVE_RATIO``
    (10×) of the largest tracking error observed. Theorem 1 is then a statement about
    errors of the size the loop has; far above it (the usual case: the bound covers the
    worst ε at every instant, and V̇ < 0 outside the ball does not bound the weights)
    it is true but says little about this run.
    """
    ratio = float(radius_min / observed_max_err_um) if observed_max_err_um > 0 else float("inf")
    return {"radius_over_error": ratio, "informative": bool(ratio <= INFORMATIVE_RATIO)}


def inside_bound(X_trajectory, bound: float, after_samples: int = 0) -> bool:
    """True when ‖X(k)‖ ≤ ``bound`` for every sample k ≥ ``after_samples``."""
    X = np.atleast_2d(np.asarray(X_trajectory, dtype=np.float64))
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"inside_bound: X_trajectory must have shape (n, 3), got {X.shape}")
    tail = X[int(after_samples):]
    return bool(np.all(np.linalg.norm(tail, axis=1) <= bound))


def approximation_error(features, H, *, ridge: float = 1e-2) -> tuple[np.ndarray, float]:
    """Ideal weights w* and ε = max_k |H(k) − w*ᵀφ(k)| over the samples given.

    Definition used for Theorem 1: H(k) = −F_h(k)/T, the LuGre force the plant reports at
    sample k over the actuator constant (V: what u3 has to cancel), φ(k) the network's
    basis along the same run, w* the ridge least-squares weights on those samples, and
    ε the largest residual |ξ(k)|: the approximation error bound of the fitted network
    on that run. The ridge (``ridge`` times the mean diagonal of ΦᵀΦ, default 1 %) keeps
    w* finite: neighbouring normalised Gaussians are nearly collinear, and without it w*
    has ‖w*‖² ~ 1e4–1e6 for an ε only ~20 % smaller. A minimax fit could lower ε further.
    """
    phi = np.asarray(features, dtype=np.float64)
    H = np.asarray(H, dtype=np.float64)
    gram = phi.T @ phi
    gram[np.diag_indices_from(gram)] += ridge * np.trace(gram) / gram.shape[0]
    w = np.linalg.solve(gram, phi.T @ H)
    return w, float(np.max(np.abs(H - phi @ w)))


def lyapunov(X, weight_errors, P, r: float) -> np.ndarray:
    """V = XᵀPX + w̃ᵀw̃/r (eq. 24) per sample; ``weight_errors`` (n, m) holds w* − ŵ."""
    X = np.atleast_2d(X)
    w = np.atleast_2d(weight_errors)
    return np.einsum("ki,ij,kj->k", X, P, X) + np.sum(w * w, axis=1) / r


# ---------------------------------------------------------------------- from a run's record


def replay(controller, reference, measured) -> dict[str, np.ndarray]:
    """Step ``controller`` (from reset) on a recorded loop: y(k) = ``measured[k]``, r(k) = ``reference[k]``.

    The controller is deterministic in (y, r), so this reproduces, sample for sample, what
    it computed on the stage: its commands ``u``, its error-state estimate ``X`` = [∫e, e,
    ė] (∫e its own integrator, e = r − y, ė = ẋ_d − v̂ with v̂ its observer's velocity) and,
    with u3 on, the network's basis ``features`` φ (CC eq. 18).
    """
    controller.reset()
    n = len(reference)
    u, X = np.empty(n), np.empty((n, 3))
    features = np.empty((n, controller.n_weights)) if controller.rbf else None
    for k in range(n):
        u[k] = controller.step(measured[k], reference[k])
        last = controller.last
        X[k] = last["X"]
        if features is not None:
            features[k] = last["phi"]
    return {"u": u, "X": X, **({"features": features} if features is not None else {})}


def record_certificate(controller_json: dict, reference, measured, applied, fs: float, *, pass_length: int,
                       command=None, skip_s: float = 0.01, smoothing_s: float = 0.001) -> dict:
    """Theorem 1's certificate of a compound tracking run, from its recorded columns.

    Where each term comes from (a real stage reports no friction, so none uses it):

    * γ, η, λmin(M), λmax(N): the configured controller alone (its model's A, B and Q, R).
    * ε = max |H − w*ᵀφ| over the last pass after its first ``skip_s`` (:func:`approximation_error`):
      φ from :func:`replay` of the controller on the record, H from
      :func:`disturbance_from_record` (the model and the measured/applied columns). With u3
      switched off there is no network and ε = max |H| (Theorem 1 with ŵ = w* = 0).
      The first 10 ms of the pass are left out: there x_d jumps from the end of the
      previous pass back to its start (not twice differentiable, as Theorem 1 assumes), and
      that join alone set ε when the whole pass was used (measured when bench tracking still
      took ε from the plant's friction: 0.245 V at the pass's sample 0, 0.152 V after 10 ms).
      bench tracking (:func:`benchmarks.compound.run_compound_experiment`) calls this
      function on its record.
    * ``inside_bound``: ‖X‖ of the controller's own estimate (replayed) within the radius
      for every sample after the first ``skip_s`` (a real stage has no other state to check).

    ``command``: the recorded controller output; the replay's largest difference from it is
    reported (``replay_max_diff_v``, 0 when the record is this controller's run).
    """
    from piezolab.control.compound import CompoundController

    controller = CompoundController.from_json(controller_json)
    reference = np.asarray(reference, dtype=np.float64)
    measured = np.asarray(measured, dtype=np.float64)
    n = len(reference)
    if not 0 < pass_length <= n:
        raise ValueError(f"pass_length: must be in 1..{n} (the record's length), got {pass_length}")
    replayed = replay(controller, reference, measured)
    model = {"k_over_T": controller.k_over_T, "c_over_T": controller.c_over_T, "m_over_T": controller.m_over_T}
    H = disturbance_from_record(model, measured, applied, fs, smoothing_s=smoothing_s)
    skip = int(round(skip_s * fs))
    if pass_length <= skip:
        raise ValueError(f"pass_length: {pass_length} samples leave nothing after the first {skip_s:g} s")
    scored = slice(n - pass_length + skip, n)
    if controller.rbf:
        _, epsilon = approximation_error(replayed["features"][scored], H[scored])
        epsilon_source = (f"max |H − w*ᵀφ| over the last pass after {skip_s * 1e3:g} ms: φ replayed from the record, H = (m/T)ẍ + (c/T)ẋ "
                          "+ (k/T)x − u from the model and the measured and applied columns (Savitzky–Golay "
                          f"{smoothing_window(fs, smoothing_s)} samples), w* their ridge least squares")
    else:
        epsilon = float(np.max(np.abs(H[scored])))
        epsilon_source = (f"u3 off: max |H| over the last pass after {skip_s * 1e3:g} ms, H = (m/T)ẍ + (c/T)ẋ + (k/T)x − u from the model "
                          "and the measured and applied columns")
    cert = certificate_for(controller, epsilon)
    norms = np.linalg.norm(replayed["X"][skip:], axis=1)
    out = {"gamma": cert.gamma, "eta": cert.eta, "epsilon": cert.epsilon, "alpha": cert.alpha, "bound": cert.bound,
           "below_stroke": cert.below_stroke, "inside_bound": bool(np.all(norms <= cert.bound)),
           "units": cert.units, "lambda_min_M": cert.lambda_min_M, "lambda_max_N": cert.lambda_max_N,
           "max_norm_X": float(norms.max()) if len(norms) else 0.0,
           # after the first skip_s of the last pass too: at a pass join x_d jumps (bench: max_norm_X_scored)
           "max_norm_X_last_pass": float(np.linalg.norm(replayed["X"][scored], axis=1).max()),
           "epsilon_source": epsilon_source, "state_source": "the controller's estimate [∫e, r − y, ẋ_d − v̂] (replayed)",
           "explanation": cert.explanation}
    # The radius at its smallest over the norm's time unit, against the error the run had.
    out.update(minimum_radius(controller, epsilon))
    out["observed_max_err_um"] = float(np.max(np.abs(reference[scored] - measured[scored])))
    out.update(radius_verdict(out["radius_min"], out["observed_max_err_um"]))
    if command is not None:
        out["replay_max_diff_v"] = float(np.max(np.abs(replayed["u"] - np.asarray(command, dtype=np.float64))))
    return out
