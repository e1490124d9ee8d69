"""The compound controller on the simulated LuGre actuators: bench tracking's compound part.

A simulation harness, kept out of the control package: it makes the plant
(``cc-actuator`` or a cc zoo member), plays records on it to identify the model as an
identification run would, closes the loop in Python and scores the passes. The
certificate itself is computed from the record only
(:func:`piezolab.control.certificate.record_certificate`), as on a stage.
"""

from __future__ import annotations

import numpy as np

from piezolab.control.certificate import certificate_for, minimum_radius, radius_verdict, record_certificate
from piezolab.control.compound import CompoundController
from piezolab.identify.continuous import SecondOrderActuator, identification_excitation
from piezolab.plants import make_plant
from piezolab.signals import design

__all__ = ["closed_loop", "identify_actuator", "run_compound_experiment", "score_pass"]


def closed_loop(controller, reference, *, plant: str = "cc-actuator", passes: int = 3, seed: int = 0,
                friction_free: bool = False, record_features: bool = False,
                weight_stride: int = 0) -> dict[str, np.ndarray]:
    """Run ``controller`` on the simulated LuGre actuator ``plant`` (``cc-actuator`` or a cc zoo
    member) with ``reference`` (µm) played ``passes`` times.

    The loop is ``y = plant.measure(); u = controller.step(y, r[k]); plant.run([[u]])``.
    Returns per-sample arrays: r, y (measured), position, velocity (µm/s), friction (N), u,
    X (the true error state [∫e, e, ė] in the controller's units: its integrator, with e
    and ė from the plant's true position and velocity), X_controller (its estimate),
    features (when ``record_features``) and, every ``weight_stride`` samples, weights and
    weight_index.
    """
    plant = make_plant(plant, seed=seed, **({"friction_free": True} if friction_free else {}))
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


REACH_SHARE, U_MAX_V = 0.8, 10.0
SLOW_SINE = {"amplitude": 3.5, "frequency": 5.0, "offset": 5.0, "phase": -np.pi / 2, "n_samples": 18000}


def identify_actuator(plant: str = "cc-actuator", seed: int = 0):
    """The compound controller's model as an identification run gets it: records played on the
    actuator *with* its friction, each from rest (as a stage is reset before each record).

    The multisine of :func:`~piezolab.identify.continuous.identification_excitation` gives
    m/T, c/T, k/T; the Dahl length is fitted on it and on a slow 5 Hz sine over the same
    1.5–8.5 V (``SLOW_SINE``; the ``degenerate`` record of experiments/cc2020-compound.toml).
    Returns the fitted :class:`~piezolab.identify.continuous.SecondOrderActuator`.
    """
    records = []
    for u in (identification_excitation(30000, seed=seed), design("sine", SLOW_SINE, 30000.0).samples):
        columns = make_plant(plant, seed=seed).run(np.asarray(u)[:, None]).columns
        records.append((columns["x.applied"], columns["x.measured"]))
    estimator = SecondOrderActuator().fit(*records[0])
    return estimator.fit_friction(records)


def run_compound_experiment(seed: int = 0, passes: int = 3, *, plant: str = "cc-actuator",
                            inputs: str = "paper", estimator=None) -> dict:
    """Compound control of the LuGre actuator ``plant`` on the XT reference, from what runs record.

    1. The model as an identification run gets it (:func:`identify_actuator`: on the
       actuator with friction; the Dahl length, for ``inputs="dahl"``, from the same
       records). ``estimator`` reuses one already fitted.
    2. The XT reference is played ``passes`` times; the last pass is scored after its
       first 10 ms, with and without u3 (``rbf=False``, same everything else).
    3. Theorem 1 from the record alone (:func:`record_certificate`, as a run's metrics
       get it): ε from the measured and applied columns and the model, the state the
       controller's estimate. Then the radius minimised over the time unit of ‖X‖
       (:func:`minimum_radius`) and against the error observed (:func:`radius_verdict`:
       ``informative`` means within 10× of it).

    Returns the JSON contract's keys (max_err_um, rms_err_um, settle_ms,
    max_err_without_rbf_um, gamma, eta, bound, informative, inside_bound) and radius_min,
    radius_min_time_unit_s, radius_over_error, alpha, epsilon, ratio, units, bound_si,
    below_stroke, inputs, dahl_length_um, the model and the friction fit.
    """
    estimator = identify_actuator(plant, seed) if estimator is None else estimator
    reference = design("xt_reference", {}, 30000.0).samples
    # An actuator that cannot reach the reference's 40 µm (identified static gain × the 10 V
    # input range) would only show saturation: the reference is scaled down to 80 % of that.
    reach_um = REACH_SHARE * estimator.static_gain_um_per_v_ * U_MAX_V
    reference_scale = min(1.0, reach_um / float(np.max(reference)))
    reference = reference * reference_scale
    n = len(reference)
    settings = {"k_over_T": estimator.k_over_T_, "c_over_T": estimator.c_over_T_,
                "m_over_T": estimator.m_over_T_, "reference": reference, "inputs": inputs}
    if inputs == "dahl":
        if estimator.friction_length_um_ is None:
            raise ValueError(f"inputs: 'dahl' needs a Dahl length and the records of {plant!r} showed none "
                             f"({estimator.friction_fit_.explained:.0%} of H explained)")
        settings["dahl_length_um"] = estimator.friction_length_um_
    compound = CompoundController(**settings)
    run = closed_loop(compound, reference, plant=plant, passes=passes, seed=seed)
    baseline = closed_loop(CompoundController(**settings, rbf=False), reference, plant=plant, passes=passes, seed=seed)
    last = passes - 1
    with_rbf, without_rbf = score_pass(run, last, n), score_pass(baseline, last, n)
    certificate = record_certificate(compound.to_json(), run["r"], run["y"], run["u"], 30000.0, pass_length=n,
                                     command=run["u"])
    radius = minimum_radius(compound, certificate["epsilon"])
    verdict = radius_verdict(radius["radius_min"], with_rbf["max_err_um"])
    cert_si = certificate_for(compound, certificate["epsilon"], si=True)
    return {
        **with_rbf,
        "max_err_without_rbf_um": without_rbf["max_err_um"],
        "rms_err_without_rbf_um": without_rbf["rms_err_um"],
        "ratio": with_rbf["max_err_um"] / without_rbf["max_err_um"],
        "gamma": certificate["gamma"], "eta": certificate["eta"], "alpha": certificate["alpha"],
        "epsilon": certificate["epsilon"], "epsilon_source": certificate["epsilon_source"],
        "bound": certificate["bound"], "units": certificate["units"],
        **radius, **verdict,
        "below_stroke": certificate["below_stroke"],
        "inside_bound": certificate["inside_bound"], "state_source": certificate["state_source"],
        "max_norm_X_last_pass": certificate["max_norm_X_last_pass"],
        "bound_si": cert_si.bound, "below_stroke_si": cert_si.below_stroke,
        "plant": plant, "inputs": inputs, "dahl_length_um": compound.dahl_length_um,
        "reference_scale": reference_scale,
        "model": {"k_over_T": estimator.k_over_T_, "c_over_T": estimator.c_over_T_, "m_over_T": estimator.m_over_T_},
        "friction_fit": estimator.friction_fit_.to_dict(),
        "explanation": certificate["explanation"],
    }
