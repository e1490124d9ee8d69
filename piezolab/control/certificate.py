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

__all__ = ["Certificate", "approximation_error", "certificate_for", "change_units", "closed_loop",
           "disturbance_from_record", "inside_bound", "lyapunov", "record_certificate", "replay",
           "run_compound_experiment", "score_pass", "theorem1"]

STROKE_UM = 50.0


@dataclass(frozen=True)
class Certificate:
    """Theorem 1's numbers for one configured controller and approximation bound ε."""

    gamma: float  # λmin(M) − η λmax(N)
    eta: float
    alpha: float  # ε²/η
    epsilon: float  # V: bound of |H − w*ᵀφ|
    bound: float  # √(α/γ), in the units of ‖X‖
    informative: bool  # bound below the stroke (same units)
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
    (``informative``); above it the statement is true but says nothing (``vacuous``).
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
    informative = bound < stroke
    verdict = "informative" if informative else "vacuous"
    text = (f"Theorem 1 ({units}): λmin(M) = {lam_m:.4g}, λmax(N) = {lam_n:.4g}, η = {eta:.4g} "
            f"(tightest: λmin(M)/(2λmax(N))), γ = {gamma:.4g} > 0, ε = {epsilon:.4g} V, "
            f"α = ε²/η = {alpha:.4g}; "
            f"V̇ < 0 whenever ‖X‖ > √(α/γ) = {bound:.4g}. Since ‖X‖ ≥ |e|, this bounds the position "
            f"error by {bound:.4g} against the 50 µm stroke ({stroke:g} in these units): {verdict}.")
    return Certificate(gamma, eta, alpha, float(epsilon), bound, informative, units, lam_m, lam_n,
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


# ---------------------------------------------------------------------- closed-loop runs


def closed_loop(controller, reference, *, passes: int = 3, seed: int = 0, friction_free: bool = False,
                record_features: bool = False, weight_stride: int = 0) -> dict[str, np.ndarray]:
    """Run ``controller`` on ``cc-actuator`` with ``reference`` (µm) played ``passes`` times.

    The loop is ``y = plant.measure(); u = controller.step(y, r[k]); plant.run([[u]])``.
    Returns per-sample arrays: r, y (measured), position, velocity (µm/s), friction (N), u,
    X (the true error state [∫e, e, ė] in the controller's units: its integrator, with e
    and ė from the plant's true position and velocity), X_controller (its estimate),
    features (when ``record_features``) and, every ``weight_stride`` samples, weights and
    weight_index.
    """
    from piezolab.plants import make_plant

    plant = make_plant("cc-actuator", seed=seed, friction_free=friction_free)
    controller.reset()
    r = np.tile(np.asarray(reference, dtype=np.float64), passes)
    n = len(r)
    cols = {name: np.empty(n) for name in ("y", "position", "velocity", "friction", "u")}
    X, Xc = np.empty((n, 3)), np.empty((n, 3))
    features = [] if record_features else None
    weights, weight_index = [], []
    tu = controller.time_unit_s
    u_block = np.empty((1, 1))
    for k in range(n):
        y = float(plant.measure()[0])
        u = controller.step(y, r[k])
        u_block[0, 0] = u
        c = plant.run(u_block).columns
        cols["y"][k], cols["u"][k] = y, u
        pos, vel = c["x.position"][0], c["x.velocity_um_s"][0]
        cols["position"][k], cols["velocity"][k], cols["friction"][k] = pos, vel, c["x.friction_n"][0]
        last = controller.last
        Xc[k] = last["X"]
        X[k] = (last["X"][0], r[k] - pos, (last["vd"] - vel) * tu)
        if features is not None:
            features.append(last["phi"])
        if weight_stride and k % weight_stride == 0:
            weights.append(controller.weights.copy())
            weight_index.append(k)
    out = {"r": r, **cols, "X": X, "X_controller": Xc}
    if features is not None:
        out["features"] = np.array(features)
    if weight_stride:
        out["weights"], out["weight_index"] = np.array(weights), np.array(weight_index)
    return out


def score_pass(run: dict[str, np.ndarray], pass_index: int, pass_length: int, *, skip: int = 300,
               band_um: float = 0.1, fs: float = 30000.0) -> dict[str, float | None]:
    """max and RMS |r − y| of one pass after its first ``skip`` samples (10 ms), and the
    time from the pass start after which |r − y| stays within ±``band_um`` (None if never)."""
    start = pass_index * pass_length
    err = np.abs(run["r"] - run["y"])[start : start + pass_length]
    scored = err[skip:]
    outside = np.flatnonzero(err > band_um)
    if len(outside) == 0:
        settle = 0.0
    elif outside[-1] == pass_length - 1:
        settle = None
    else:
        settle = float((outside[-1] + 1) / fs * 1e3)
    return {"max_err_um": float(scored.max()), "rms_err_um": float(np.sqrt(np.mean(scored ** 2))),
            "settle_ms": settle}


def run_compound_experiment(seed: int = 0, passes: int = 3) -> dict:
    """The issue's benchmark: compound control of ``cc-actuator`` on the XT reference.

    1. The linear part m/T, c/T, k/T is identified (:class:`SecondOrderActuator`, output
       error) on the friction-free actuator, i.e. the model is the plant's linear part,
       as CC assumes (H = −F_h/T is then exactly the friction).
    2. The XT reference is played ``passes`` times; the last pass is scored after its
       first 10 ms, with and without u3 (``rbf=False``, same everything else).
    3. ε = max |H − w*ᵀφ| over the scored pass, H = −F_h/T from the plant's friction
       (simulation only, T = 5 N/V), w* the least-squares weights on the same samples;
       Theorem 1's certificate in the controller's units (µm, ms) and, for contrast, in SI.
    4. ``inside_bound``: ‖X‖ (true state) within the radius for the whole run after its
       first 10 ms (pass joins included, although there x_d is not twice differentiable
       as Theorem 1 assumes).

    Returns the issue's keys (max_err_um, rms_err_um, settle_ms, max_err_without_rbf_um,
    gamma, eta, bound, informative, inside_bound) and alpha, epsilon, ratio, units,
    bound_si, informative_si, the largest ‖X‖, the model and the certificate's text.
    """
    from piezolab.control.compound import CompoundController
    from piezolab.identify.continuous import SecondOrderActuator, identification_excitation
    from piezolab.plants import make_plant
    from piezolab.plants.cc_actuator import CC_PARAMETERS
    from piezolab.signals import design

    u_id = identification_excitation(30000, seed=seed)
    ident_plant = make_plant("cc-actuator", seed=seed, friction_free=True)
    record = ident_plant.run(u_id[:, None])
    model = SecondOrderActuator().fit(record.columns["x.applied"], record.columns["x.measured"])
    reference = design("xt_reference", {}, 30000.0).samples
    n = len(reference)
    settings = {"k_over_T": model.k_over_T_, "c_over_T": model.c_over_T_, "m_over_T": model.m_over_T_,
                "reference": reference}
    compound = CompoundController(**settings)
    run = closed_loop(compound, reference, passes=passes, seed=seed, record_features=True)
    baseline = closed_loop(CompoundController(**settings, rbf=False), reference, passes=passes, seed=seed)
    last = passes - 1
    with_rbf, without_rbf = score_pass(run, last, n), score_pass(baseline, last, n)
    scored = slice(last * n, passes * n)
    H = -run["friction"][scored] / CC_PARAMETERS.T
    _, epsilon = approximation_error(run["features"][scored], H)
    cert = certificate_for(compound, epsilon)
    cert_si = certificate_for(compound, epsilon, si=True)
    norms = np.linalg.norm(run["X"][300:], axis=1)
    scored_norms = np.linalg.norm(run["X"][last * n + 300 : passes * n], axis=1)
    return {
        **with_rbf,
        "max_err_without_rbf_um": without_rbf["max_err_um"],
        "rms_err_without_rbf_um": without_rbf["rms_err_um"],
        "ratio": with_rbf["max_err_um"] / without_rbf["max_err_um"],
        "gamma": cert.gamma, "eta": cert.eta, "alpha": cert.alpha, "epsilon": epsilon,
        "bound": cert.bound, "informative": cert.informative, "units": cert.units,
        "inside_bound": inside_bound(run["X"], cert.bound, after_samples=300),
        "max_norm_X_after_10ms": float(norms.max()),  # at the pass joins (x_d jumps 1.9 µm, ẋ_d 10 µm/ms)
        "max_norm_X_scored": float(scored_norms.max()),
        "bound_si": cert_si.bound, "informative_si": cert_si.informative,
        "model": {"k_over_T": model.k_over_T_, "c_over_T": model.c_over_T_, "m_over_T": model.m_over_T_},
        "explanation": cert.explanation,
    }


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


def smoothing_window(fs: float, smoothing_s: float) -> int:
    """Odd Savitzky–Golay window of about ``smoothing_s`` seconds (at least 5 samples)."""
    window = max(5, int(round(smoothing_s * fs)))
    return window if window % 2 else window + 1


def disturbance_from_record(model: dict[str, float], measured, applied, fs: float, *,
                            smoothing_s: float = 0.001) -> np.ndarray:
    """H(k) (V): what the model does not explain, from the record alone (no friction needed).

    CC eq. 3 in the model's ratios reads (m/T)ẍ + (c/T)ẋ + (k/T)x = u + H with H = −F_h/T
    when the model is the plant's linear part, so

        H = (m/T) ẍ + (c/T) ẋ + (k/T) x − u .

    x, ẋ, ẍ come from the measured position (µm → m) and u from the applied command, both
    through the same cubic Savitzky–Golay filter of ``smoothing_s`` (1 ms, 31 samples): the
    sensor's 2 nm of noise, differentiated twice at 30 kHz, would otherwise swamp H (σ ≈
    0.09 V on the m/T ẍ term alone), and filtering u the same way keeps both sides of the
    equation on the same footing (the ZOH command jumps every sample). Checked on
    ``cc-actuator`` with the XT reference (tests/unit/test_control_runner_compound.py): the
    ε of this H is within 10 % of the ε of the plant's true −F_h/T (0.5 ms leaves noise,
    up to +55 %; 2 ms smooths the friction's reversals away, up to +70 %) — except right
    after a jump of x_d (a pass join), where the smoothing cannot follow: ε is taken after
    the first 10 ms of a pass.
    """
    from scipy.signal import savgol_filter

    y = np.asarray(measured, dtype=np.float64) * 1e-6
    window = smoothing_window(fs, smoothing_s)
    if len(y) < window:
        raise ValueError(f"record: {len(y)} samples are fewer than the {window}-sample smoothing window")
    x = savgol_filter(y, window, 3)
    v = savgol_filter(y, window, 3, deriv=1) * fs
    a = savgol_filter(y, window, 3, deriv=2) * fs ** 2
    u = savgol_filter(np.asarray(applied, dtype=np.float64), window, 3)
    return model["m_over_T"] * a + model["c_over_T"] * v + model["k_over_T"] * x - u


def record_certificate(controller_json: dict, reference, measured, applied, fs: float, *, pass_length: int,
                       command=None, skip_s: float = 0.01, smoothing_s: float = 0.001) -> dict:
    """Theorem 1's certificate of a compound tracking run, from its recorded columns.

    Where each term comes from (a real stage reports no friction, so none uses it):

    * γ, η, λmin(M), λmax(N): the configured controller alone (its model's A, B and Q, R).
    * ε = max |H − w*ᵀφ| over the last pass after its first ``skip_s`` (:func:`approximation_error`):
      φ from :func:`replay` of the controller on the record, H from
      :func:`disturbance_from_record` (the model and the measured/applied columns). With u3
      switched off there is no network and ε = max |H| (Theorem 1 with ŵ = w* = 0).
      Unlike :func:`run_compound_experiment` (bench tracking: the whole third pass, with
      the plant's friction), the first 10 ms of the pass are left out: there x_d jumps from
      the end of the previous pass back to its start (not twice differentiable, as Theorem 1
      assumes), and that join alone sets bench's ε (0.245 V at the pass's sample 0; 0.152 V
      after 10 ms, on the plant's friction).
    * ``inside_bound``: ‖X‖ of the controller's own estimate (replayed) within the radius
      for every sample after the first ``skip_s`` (bench tracking uses the plant's true
      state instead, which only a simulation has).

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
           "informative": cert.informative, "inside_bound": bool(np.all(norms <= cert.bound)),
           "units": cert.units, "lambda_min_M": cert.lambda_min_M, "lambda_max_N": cert.lambda_max_N,
           "max_norm_X": float(norms.max()) if len(norms) else 0.0,
           # after the first skip_s of the last pass too: at a pass join x_d jumps (bench: max_norm_X_scored)
           "max_norm_X_last_pass": float(np.linalg.norm(replayed["X"][scored], axis=1).max()),
           "epsilon_source": epsilon_source, "state_source": "the controller's estimate [∫e, r − y, ẋ_d − v̂] (replayed)",
           "explanation": cert.explanation}
    if command is not None:
        out["replay_max_diff_v"] = float(np.max(np.abs(replayed["u"] - np.asarray(command, dtype=np.float64))))
    return out
