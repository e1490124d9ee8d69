"""Identification step 2, the hysteresis families, the joint refinement and the whole
sandwich procedure on ``xt-stage`` (X axis, seed 0).

Figures are printed (``pytest -s``) and asserted at what is achieved, with a margin.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from piezolab.hysteresis import pi_operator
from piezolab.identify._settings import SettingsError
from piezolab.identify.baselines import ARXEstimator, PIEstimator
from piezolab.identify.hysteresis_fit import (
    BoucWenFit,
    DiscretePreisach,
    ExpandedInputNN,
    GeneralizedPI,
    NotFittedError,
    fit_inverse,
    levenberg_marquardt,
)
from piezolab.identify.refine import refine_sandwich, sandwich_rms
from piezolab.identify.registry import FAMILY_NAMES
from piezolab.identify.step2 import (
    FINE_OPERATORS,
    STRUCTURE_FAMILIES,
    fit_sandwich,
    identification_signals,
    inverse_noise_gain,
    reconstruct,
    reconstruct_w1,
    reconstruct_w2,
)
from piezolab.models.base import model_from_json
from piezolab.models.hysteresis_models import BoucWenHysteresis
from piezolab.models.lti import LTIModel
from piezolab.models.sandwich import SandwichModel
from piezolab.plants import make_plant
from piezolab.signals import design
from plant_truth import xt_stage_truth

FS = 30000.0
NOISE_UM = 0.002


def run_x(u: np.ndarray, seed: int = 0) -> dict[str, np.ndarray]:
    record = make_plant("xt-stage", seed=seed).run(np.column_stack([u, u]))
    return {k: record.columns[f"x.{k}"] for k in ("applied", "measured", "position", "w1", "w2")}


def errors(y, y_hat) -> tuple[float, float]:
    e = np.asarray(y) - np.asarray(y_hat)
    return float(np.max(np.abs(e))), float(np.sqrt(np.mean(e * e)))


@pytest.fixture(scope="module")
def data():
    signals = identification_signals(FS)
    out = {name: run_x(u) for name, u in signals.items()}
    out["validation"] = run_x(design("xt_validation", {}, FS).samples)
    out["validation_no_pulses"] = run_x(design("xt_validation", {"n_pulses": 0}, FS).samples)
    return out


@pytest.fixture(scope="module")
def truth():
    return xt_stage_truth("x")  # L̂1 = 4.359·0.7·L1, L̂2 = L2 (b21 = 1), ŵ1 = gain·w1


@pytest.fixture(scope="module")
def true_h(truth):
    """The plant's H in the sandwich normalisation: Ĥ[ŵ1] = H[ŵ1/gain], slope 1 at the origin."""
    return BoucWenHysteresis(4.359, 0.30, 0.50, 0.20).rescaled_input(truth.gain)


@pytest.fixture(scope="module")
def paths(data, truth):
    """Noise-free ŵ1 paths of the identification records and of the held-out record."""
    ident = [truth.gain * data[k]["w1"] for k in ("degenerated", "swept_sine", "pulse_sweep")]
    return ident, truth.gain * data["heldout"]["w1"]


def ident_records(data):
    return [(data[k]["applied"], data[k]["measured"]) for k in ("degenerated", "swept_sine", "pulse_sweep")]


@pytest.fixture(scope="module")
def full_fit(data):
    """The whole procedure, step 1 (RGIA on the degenerated record) included; warm JIT first."""
    args = (data["degenerated"]["applied"], data["degenerated"]["measured"],
            data["swept_sine"]["applied"], data["swept_sine"]["measured"])
    kwargs = dict(heldout=(data["heldout"]["applied"], data["heldout"]["measured"]),
                  extra=[(data["pulse_sweep"]["applied"], data["pulse_sweep"]["measured"])])
    fit_sandwich(*args, **kwargs, family="bw")  # compiles/loads every numba kernel
    wall, cpu = time.perf_counter(), time.process_time()
    fit = fit_sandwich(*args, **kwargs)
    return fit, (time.perf_counter() - wall, time.process_time() - cpu)


# --------------------------------------------------------------------------- reconstruction (eq. 22–23)


def test_w1_reconstruction_is_the_true_w1_up_to_the_normalisation(data, truth):
    r = data["swept_sine"]
    w1_hat = reconstruct_w1(truth.l1, r["applied"])
    assert truth.gain == pytest.approx(4.359 * 0.7)
    np.testing.assert_allclose(w1_hat, truth.gain * r["w1"], rtol=0, atol=1e-12 * truth.gain * np.max(r["w1"]))


def test_w2_reconstruction_inverts_l2_on_the_measurement_with_the_stated_noise_gain(data, truth):
    gain = inverse_noise_gain(truth.l2)
    assert gain == pytest.approx(1.135, abs=2e-3)
    r = data["swept_sine"]
    w1_hat, w2_hat = reconstruct(truth.l1, truth.l2, r["applied"], r["measured"])
    assert len(w1_hat) == len(w2_hat) == len(r["applied"]) - 1  # ŵ2(k) needs y(k + 1)
    e = w2_hat - r["w2"][: len(w2_hat)]  # ŵ2 = w2 (b21 = 1)
    rms = float(np.sqrt(np.mean(e**2)))
    print(f"\nŵ2 − w2 on the sweep: RMS {rms * 1e3:.2f} nm, max {np.max(np.abs(e)) * 1e3:.2f} nm "
          f"(noise gain {gain:.3f} × 2 nm + ADC)")
    assert abs(np.mean(e)) < 2e-4
    assert 0.9 * gain * NOISE_UM < rms < 1.25 * gain * NOISE_UM


def test_w2_reconstruction_of_a_non_minimum_phase_l2_runs_backwards():
    l2 = LTIModel((0.0, 1.0, -1.6), (1.0, -0.5, 0.1))  # zero at 1.6: causal inversion would explode
    w2 = np.sin(np.arange(600) / 15.0) * np.hanning(600)
    y = l2.simulate(w2)
    w2_hat = reconstruct_w2(l2, y)
    np.testing.assert_allclose(w2_hat[:-30], w2[: len(w2_hat) - 30], atol=1e-9)
    assert np.isfinite(inverse_noise_gain(l2))


# --------------------------------------------------------------------------- the families


PI_TRUTH = dict(thresholds=np.linspace(0.6, 9.0, 15), weights=0.08 * np.exp(-np.linspace(0.6, 9.0, 15) / 4.0),
                linear=0.9)


def pi_truth(x):
    """A Prandtl–Ishlinskii (play-operator) hysteresis: no Bouc–Wen in it."""
    return pi_operator(x, **PI_TRUTH)


def cross_fit(estimator, truth_fn, paths):
    ident, held = paths
    start = time.perf_counter()
    estimator.fit(ident, [truth_fn(x) for x in ident])
    seconds = time.perf_counter() - start
    target = truth_fn(held)
    emax, erms = errors(target, estimator.model_.simulate(held))
    return emax / np.ptp(target), erms / np.ptp(target), seconds


@pytest.mark.parametrize("family, truth_name, max_rel_rms", [
    ("bw", "pi", 0.02), ("gpi", "bw", 0.02), ("nn", "bw", 0.02), ("nn", "pi", 0.02), ("bw", "bw", 1e-6),
])
def test_each_family_fits_a_hysteresis_it_does_not_share_a_form_with(family, truth_name, max_rel_rms, paths,
                                                                      true_h):
    truth_fn = pi_truth if truth_name == "pi" else true_h.simulate
    est = {"bw": BoucWenFit(), "gpi": GeneralizedPI(), "nn": ExpandedInputNN(inverse=False)}[family]
    rel_max, rel_rms, seconds = cross_fit(est, truth_fn, paths)
    print(f"\n{family} on {truth_name}: held-out path error max {100 * rel_max:.3f} %, RMS {100 * rel_rms:.3f} % "
          f"of the output range; fit {seconds:.2f} s")
    assert rel_rms < max_rel_rms


def test_bouc_wen_fit_recovers_the_plant_h(paths, true_h):
    ident, _ = paths
    est = BoucWenFit().fit(ident, [true_h.simulate(x) for x in ident])
    for name in ("d", "alpha", "beta", "gamma"):
        assert getattr(est.model_, name) == pytest.approx(getattr(true_h, name), rel=1e-6)


def test_network_training_series_parallel_then_free_run(data, truth):
    pairs = [reconstruct(truth.l1, truth.l2, r[0], r[1]) for r in ident_records(data)]
    est = ExpandedInputNN(inverse=False).fit([p[0] for p in pairs], [p[1] for p in pairs])
    trace = np.asarray(est.mse_trace_)
    print(f"\nNN series-parallel: {est.n_epochs_} LM epochs ({est.stop_reason_}), MSE {trace[0]:.3e} → "
          f"{trace[-1]:.4e}; its free run: MSE {est.sp_free_run_mse_:.3e} (stable {est.sp_stable_}); "
          f"after {est.parallel_epochs_} free-run epochs: MSE {est.free_run_mse_:.3e}")
    assert np.all(np.diff(trace) < 0)  # LM accepts only decreasing steps
    assert len(trace) == est.n_epochs_ + 1
    assert est.model_.m == 1 and est.model_.n == 2 and est.model_.n_hidden == 12  # 2 + 2 + 2 = 6 inputs
    assert trace[-1] < 2e-4
    assert est.free_run_mse_ <= est.sp_free_run_mse_
    assert est.model_.stable


def test_network_unstable_in_free_run_is_reset_and_trained_on_the_free_run_error(data, truth):
    """On the degenerated record + the paper's sweep the series-parallel network's linear
    path has a root outside the unit circle: c is reset to 0 and the free-run epochs follow."""
    pairs = [reconstruct(truth.l1, truth.l2, data[k]["applied"], data[k]["measured"])
             for k in ("degenerated", "swept_sine")]
    est = ExpandedInputNN(inverse=False).fit([p[0] for p in pairs], [p[1] for p in pairs])
    print(f"\nNN on degenerated + sweep: series-parallel MSE {est.mse_trace_[-1]:.3e}, free run unstable "
          f"({est.sp_free_run_mse_}); after reset and {est.parallel_epochs_} free-run epochs MSE {est.free_run_mse_:.3e}")
    assert not est.sp_stable_ and est.info_["reset_linear_path"]
    assert est.model_.stable and np.isfinite(est.free_run_mse_) and est.parallel_epochs_ > 0
    assert np.all(np.diff(est.parallel_mse_trace_) < 0)


def test_levenberg_marquardt_on_a_curve_fit():
    t = np.linspace(0, 3, 200)
    target = 2.5 * np.exp(-1.3 * t) + 0.4 * np.sin(2.0 * t)

    def fun(p, jacobian):
        model = p[0] * np.exp(-p[1] * t) + p[2] * np.sin(p[3] * t)
        e = target - model
        if not jacobian:
            return e
        jac = np.column_stack([np.exp(-p[1] * t), -p[0] * t * np.exp(-p[1] * t), np.sin(p[3] * t),
                               p[2] * t * np.cos(p[3] * t)])
        return e, jac

    result = levenberg_marquardt(fun, np.array([1.0, 1.0, 1.0, 1.5]), max_epochs=200, tol=1e-12, goal=1e-24)
    p = result.p * [1, 1, np.sign(result.p[3]), np.sign(result.p[3])]  # (c, ω) and (−c, −ω) are one curve
    np.testing.assert_allclose(p, [2.5, 1.3, 0.4, 2.0], rtol=1e-7)
    assert result.stop_reason in ("goal", "plateau", "gradient", "damping")
    assert np.all(np.diff(result.mse_trace) < 0)


def test_estimators_have_the_scikit_learn_shape(paths, true_h):
    ident, _ = paths
    targets = [true_h.simulate(x) for x in ident]
    for cls in (BoucWenFit, GeneralizedPI, ExpandedInputNN):
        est = cls()
        with pytest.raises(NotFittedError):
            est.simulate(ident[0])
        assert not hasattr(est, "model_")
        assert set(est.get_params()) >= set(cls()._limits)
    with pytest.raises(SettingsError, match="n_hidden"):
        ExpandedInputNN(n_hidden=0).fit(ident, targets)
    with pytest.raises(SettingsError, match="op_weights"):
        ExpandedInputNN(op_weights="random").fit(ident, targets)
    est = GeneralizedPI(degree=2)
    assert est.fit(ident[1], targets[1]) is est  # one record as plain arrays
    assert est.model_.fitted_on["settings"]["degree"] == 2


# --------------------------------------------------------------------------- JSON and inverses


def models_of_every_type(paths, true_h, truth):
    ident, _ = paths
    targets = [true_h.simulate(x) for x in ident]
    nn = ExpandedInputNN(max_epochs=5, parallel_epochs=2).fit(ident, targets)
    gpi = GeneralizedPI().fit(ident, targets)
    bw = BoucWenFit().fit(ident, targets)
    preisach = DiscretePreisach().fit(ident, targets)
    models = [bw.model_, bw.inverse_model_, gpi.model_, gpi.inverse_model_, nn.model_, nn.inverse_model_,
              preisach.model_, preisach.inverse_model_]
    models.append(SandwichModel(truth.l1, bw.model_, truth.l2, bw.inverse_model_))
    models.append(SandwichModel(truth.l1, nn.model_, truth.l2))
    return models


def test_json_round_trips_are_bit_exact(paths, true_h, truth):
    models = models_of_every_type(paths, true_h, truth)
    assert {m.to_json()["type"] for m in models} == {
        "bouc_wen_h", "bouc_wen_h_inverse", "gpi_h", "gpi_h_inverse", "expanded_nn_h", "preisach_h",
        "preisach_h_inverse", "sandwich"}
    assert models[5].operator == "backlash_inverse"
    u = design("xt_validation", {}, FS).samples
    for model in models:
        text = json.dumps(model.to_json())
        back = model_from_json(json.loads(text))
        assert type(back) is type(model) and json.dumps(back.to_json()) == text
        x = u if isinstance(model, SandwichModel) else truth.l1.simulate(u)
        assert np.array_equal(back.simulate(x), model.simulate(x))


def test_inverse_round_trips(paths, true_h):
    ident, held = paths
    targets = [true_h.simulate(x) for x in ident]
    v = true_h.simulate(held)  # a path of the kind a controller asks for
    report = {}
    for cls in (BoucWenFit, GeneralizedPI, ExpandedInputNN):
        est = cls().fit(ident, targets)
        v_model = est.model_.simulate(held)  # reachable by the model
        back = est.model_.simulate(est.inverse_model_.simulate(v_model))
        report[cls.__name__] = errors(v_model, back)
        print(f"\n{cls.__name__}: H(H⁻¹(v)) − v max {report[cls.__name__][0]:.3e}, RMS {report[cls.__name__][1]:.3e} "
              f"(v range {np.ptp(v):.1f})")
    assert report["BoucWenFit"][0] < 1e-9
    assert report["GeneralizedPI"][0] < 1e-9
    assert report["ExpandedInputNN"][1] < 0.02 * np.ptp(v)
    bw_inverse = fit_inverse(true_h, [])[0]
    assert np.max(np.abs(true_h.simulate(bw_inverse.simulate(v)) - v)) < 1e-9


# --------------------------------------------------------------------------- sandwich, refinement, selection


def test_sandwich_model_is_l2_after_h_after_l1(truth, true_h, data):
    model = SandwichModel(truth.l1, true_h, truth.l2)
    u = data["validation"]["applied"]
    np.testing.assert_array_equal(model.simulate(u), truth.l2.simulate(true_h.simulate(truth.l1.simulate(u))))
    nested = model.to_json()["params"]
    assert [nested[k]["type"] for k in ("l1", "h", "l2")] == ["lti", "bouc_wen_h", "lti"]
    # the true plant in this normalisation reproduces the position exactly
    np.testing.assert_allclose(model.simulate(u), data["validation"]["position"], atol=1e-9)


def test_refinement_pins_wrong_linear_parts(data, truth, true_h):
    """Start from the right H and deliberately wrong L1/L2 that fit the degenerated record well."""
    wrong = SandwichModel(LTIModel((0.0, 0.80), (1.0, -0.55, -0.10)), true_h,
                          LTIModel((0.0, 1.0, -0.05), (1.0, -0.60, 0.15)))
    records = ident_records(data)
    refined = refine_sandwich(wrong, records)
    print(f"\nrefinement from wrong linear parts: RMS {refined.fitted_on['rms_before'] * 1e3:.1f} → "
          f"{refined.fitted_on['rms_after'] * 1e3:.2f} nm in {refined.fitted_on['epochs']} epochs "
          f"({refined.fitted_on['seconds']:.2f} s)")
    assert sandwich_rms(refined, records) < 1.02 * NOISE_UM
    np.testing.assert_allclose(refined.l1.a, truth.l1.a, atol=2e-3)
    np.testing.assert_allclose(refined.l2.a, truth.l2.a, atol=2e-3)
    np.testing.assert_allclose(refined.l1.b, truth.l1.b, rtol=2e-3, atol=1e-12)
    assert refined.l2.b[1] == 1.0 and refined.h.initial_slope == pytest.approx(1.0)


def test_full_procedure_pins_l1_and_l2_from_step1_output(full_fit, data, truth):
    fit, _ = full_fit
    r = data["validation"]
    # A delay commutes with a rate-independent Ĥ, so the records fix the sum of L̂1's and L̂2's
    # delays, not how it is split: compare ŵ1 and L̂2 with the plant's once aligned by the split.
    shift = truth.l1.delay - fit.model.l1.delay  # samples the model's L̂1 has fewer than the plant's
    assert fit.model.l1.delay + fit.model.l2.delay == truth.l1.delay + truth.l2.delay
    n = len(r["applied"]) - abs(shift)
    refined_w1 = fit.model.l1.simulate(r["applied"])[max(-shift, 0):][:n]
    true_w1 = (truth.gain * r["w1"])[max(shift, 0):][:n]
    rel = lambda w: float(np.max(np.abs(w - true_w1)) / np.max(true_w1))  # noqa: E731
    if fit.l1_step1 is not None and not shift:  # step 1 runs when the structure leaves L̂1 a sample of delay
        print(f"\nŵ1 on validation vs gain·w1: step 1 {100 * rel(fit.l1_step1.simulate(r['applied'])):.2f} %, "
              f"refined {100 * rel(refined_w1):.4f} %; step-1 L1 a {np.round(fit.l1_step1.a, 3)}, "
              f"L2 a {np.round(fit.l2_step1.a, 3)}")
    else:
        print(f"\nstep 1: {fit.failed.get('step1')}; refined ŵ1 vs gain·w1 (delay split {shift:+d}) "
              f"{100 * rel(refined_w1):.4f} %")
    assert rel(refined_w1) < 2e-3
    # The orders are chosen from the data (a larger L̂2 may carry a pole cancelled by a zero), so
    # the property is L̂2's response, not its coefficients: its impulse response is the plant's.
    impulse = np.zeros(60)
    impulse[0] = 1.0
    model_l2, true_l2 = fit.model.l2.simulate(impulse), truth.l2.simulate(impulse)
    np.testing.assert_allclose(model_l2[max(shift, 0):][:50], true_l2[max(-shift, 0):][:50], atol=5e-3)


def test_selection_picks_the_lowest_held_out_error(full_fit):
    fit, _ = full_fit
    assert set(fit.families) == set(FAMILY_NAMES) and fit.heldout == "record"
    best = min(fit.families.values(), key=lambda r: r.heldout_max)
    assert fit.family == best.family and fit.model is fit.families[fit.family].model
    assert fit.model.h_inverse is not None  # Ĥ⁻¹ of the chosen family


def test_a_structure_given_by_hand_gets_the_searched_structures_starts(full_fit, data):
    """Imposing the structure the search chose must not lose the starts the search gives it
    (the cheap fits' refined linear parts; the generalised PI's projection above all)."""
    fit, _ = full_fit
    given = fit_sandwich(data["degenerated"]["applied"], data["degenerated"]["measured"],
                         data["swept_sine"]["applied"], data["swept_sine"]["measured"],
                         heldout=(data["heldout"]["applied"], data["heldout"]["measured"]),
                         extra=[(data["pulse_sweep"]["applied"], data["pulse_sweep"]["measured"])],
                         family="gpi", structure=fit.structure)
    assert given.structure == fit.structure
    assert [entry["chosen"] for entry in given.structures] == [True]
    starts = given.families["gpi"].starts
    assert {"structure (gpi)", f"structure (gpi, {FINE_OPERATORS} plays)"} <= set(starts), starts
    assert set(given.structures[0]["families"]) == set(STRUCTURE_FAMILIES)


def test_selection_without_held_out_record_uses_the_sweep_tail(data, truth):
    fit = fit_sandwich(data["degenerated"]["applied"], data["degenerated"]["measured"],
                       data["swept_sine"]["applied"], data["swept_sine"]["measured"],
                       step1=(truth.l1, truth.l2), family="bw")
    assert fit.heldout == "sweep tail" and set(fit.families) == {"bw"}
    assert fit.families["bw"].heldout_max < 0.012


def test_validation_targets(full_fit, data):
    fit, (wall, cpu) = full_fit
    rows, figures = [], {}
    for name, r in fit.families.items():
        with_p = errors(data["validation"]["measured"], r.model.simulate(data["validation"]["applied"]))
        without = errors(data["validation_no_pulses"]["measured"],
                         r.model.simulate(data["validation_no_pulses"]["applied"]))
        figures[name] = (with_p, without)
        rows.append(f"{name}: held-out max {r.heldout_max:.4f} RMS {r.heldout_rms:.4f} | validation max/RMS "
                    f"{with_p[0]:.4f}/{with_p[1]:.4f}, no pulses {without[0]:.4f}/{without[1]:.4f} µm | "
                    f"start {r.start} | {r.seconds}")
    for name, cls in (("arx", ARXEstimator), ("pi", PIEstimator)):  # each on every record it can take
        best = None
        for record in ("swept_sine", "pulse_sweep"):
            est = cls().fit(data[record]["applied"], data[record]["measured"])
            e = errors(data["validation"]["measured"], est.simulate(data["validation"]["applied"]))
            rows.append(f"baseline {name} on {record}: validation max {e[0]:.3f} µm, RMS {e[1]:.3f} µm")
            best = e if best is None or e[0] < best[0] else best
        figures[name] = (best, None)
    print("\n" + "\n".join(rows) + f"\nchosen {fit.family}; whole procedure {wall:.2f} s wall, {cpu:.2f} s CPU "
          f"{fit.timings}")
    chosen_with, chosen_without = figures[fit.family]
    assert chosen_with[0] <= 0.03
    assert chosen_without[0] <= 0.015
    assert figures["nn"][0][0] < min(figures["arx"][0][0], figures["pi"][0][0])
    # The time budget is a benchmark's figure (`piezolab bench zoo`'s fit_seconds), not a test's.
