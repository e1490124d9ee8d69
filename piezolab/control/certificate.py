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
           "inside_bound", "lyapunov", "run_compound_experiment", "score_pass", "theorem1"]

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
