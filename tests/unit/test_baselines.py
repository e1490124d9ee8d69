"""Baseline estimators (PI, ARX) of XT §5.1 and their models, on the reference plant.

Measured on ``xt-stage`` X, seed 0 (fit: default swept_sine; validation: default
xt_validation, the clamped ``x.applied`` as input, from a fresh plant):

============================  ===============  ==============
model                         validation max   validation RMS
============================  ===============  ==============
ARX(4, 4, 1) + constant       3.14 µm          1.03 µm
PI 200 plays, RLS, R = span/2 67.4 µm          8.07 µm
PI 200 plays, RLS, R = span/4 42.0 µm          3.01 µm
constant (mean of the fit y)  20.1 µm          6.42 µm
============================  ===============  ==============

The PI model's worst errors are at the ±10 V pulses, which a static model passes on in
full while the plant's L1 filters them; with thresholds up to half the span, the plays
that reverse only in the sweep's first, fastest cycles fit the sweep but do not carry
over (see PIEstimator).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from piezolab.identify.baselines import ARXEstimator, NotFittedError, PIEstimator, rls
from piezolab.models.arx import ARXModel
from piezolab.models.base import model_from_json
from piezolab.models.pi import PIModel
from piezolab.plants import make_plant
from piezolab.signals import design

FS = 30000.0


def run_x(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(applied, measured) of the X axis of a fresh ``xt-stage`` (seed 0) driven by u."""
    record = make_plant("xt-stage", seed=0).run(np.column_stack([u, np.zeros_like(u)]))
    return record.columns["x.applied"], record.columns["x.measured"]


@pytest.fixture(scope="module")
def sweep():
    return run_x(design("swept_sine", {}, FS).samples)


@pytest.fixture(scope="module")
def validation():
    return run_x(design("xt_validation", {}, FS).samples)


def errors(model, record) -> tuple[float, float]:
    u, y = record
    e = model.simulate(u) - y
    return float(np.max(np.abs(e))), float(np.sqrt(np.mean(e**2)))


def constant_errors(fit_record, record) -> tuple[float, float]:
    e = record[1] - np.mean(fit_record[1])
    return float(np.max(np.abs(e))), float(np.sqrt(np.mean(e**2)))


# ---------------------------------------------------------------------- the shared estimator check


def check_estimator(est, u: np.ndarray, y: np.ndarray) -> None:
    """What every identification estimator must do (scikit-learn's shape)."""
    name = type(est).__name__
    settings = est.get_params()
    with pytest.raises(TypeError):
        type(est)(*settings.values())  # settings are keyword-only
    assert not hasattr(est, "model_")
    with pytest.raises(NotFittedError, match=f"This {name} is not fitted yet"):
        est.simulate(u)
    assert isinstance(NotFittedError(), (ValueError, AttributeError))
    assert est.fit(u, y) is est
    assert est.get_params() == settings  # fit learns, it never rewrites settings
    learned = [a for a in vars(est) if a.endswith("_")]
    assert "model_" in learned and all(a.rstrip("_") not in settings for a in learned)
    fitted_on = est.model_.fitted_on
    assert fitted_on["estimator"] == name and fitted_on["n_samples"] == len(u)
    assert fitted_on["settings"] == settings
    # JSON round trip: the text form rebuilds a model that predicts the same samples
    text = json.dumps(est.model_.to_json())
    again = model_from_json(json.loads(text))
    assert type(again) is type(est.model_) and again == est.model_
    assert again.fitted_on == fitted_on
    np.testing.assert_array_equal(again.simulate(u), est.simulate(u))
    # refitting gives the same model (deterministic)
    assert type(est)(**settings).fit(u, y).model_ == est.model_
    with pytest.raises(ValueError, match="u, y: two 1-D records of equal length"):
        type(est)(**settings).fit(u, y[:-1])
    with pytest.raises(ValueError, match="u, y: samples must be finite"):
        type(est)(**settings).fit(np.where(np.arange(len(u)) == 5, np.nan, u), y)


@pytest.mark.parametrize("make", [ARXEstimator, lambda: PIEstimator(n_operators=50)], ids=["arx", "pi"])
def test_check_estimator(make, sweep):
    check_estimator(make(), *sweep)


@pytest.mark.parametrize(
    ("est", "message"),
    [
        (PIEstimator(n_operators=0), r"PIEstimator.n_operators: must be an integer in \[1, 10000\], got 0"),
        (PIEstimator(n_operators=2.5), r"PIEstimator.n_operators: must be an integer"),
        (PIEstimator(method="svd"), r"PIEstimator.method: must be one of \['rls', 'lstsq', 'ridge', 'nnls'\]"),
        (PIEstimator(forgetting=1.5), r"PIEstimator.forgetting: must be a finite number in \(0, 1\], got 1.5"),
        (PIEstimator(p0=0.0), r"PIEstimator.p0: must be a finite number in \(0, inf\)"),
        (PIEstimator(max_threshold=-1.0), r"PIEstimator.max_threshold: must be a finite number in \(0, inf\)"),
        (PIEstimator(ridge_alpha=float("nan")), r"PIEstimator.ridge_alpha: must be a finite number"),
        (ARXEstimator(na=-1), r"ARXEstimator.na: must be an integer in \[0, 100\], got -1"),
        (ARXEstimator(nb=0), r"ARXEstimator.nb: must be an integer in \[1, 100\], got 0"),
        (ARXEstimator(nk=True), r"ARXEstimator.nk: must be an integer"),
    ],
)
def test_settings_are_validated_in_fit_naming_the_field_and_limit(est, message, sweep):
    with pytest.raises(ValueError, match=message):
        est.fit(*sweep)


def test_too_short_records_are_refused():
    with pytest.raises(ValueError, match="u, y: at least 201 samples are required, got 100"):
        PIEstimator().fit(np.linspace(0, 1, 100), np.zeros(100))
    with pytest.raises(ValueError, match="the input is constant"):
        PIEstimator(n_operators=2).fit(np.ones(10), np.zeros(10))


# ---------------------------------------------------------------------- on the reference plant


def test_arx_on_the_plant(sweep, validation):
    model = ARXEstimator().fit(*sweep).model_
    val_max, val_rms = errors(model, validation)
    _, const_rms = constant_errors(sweep, validation)
    assert val_max < 6.0 and val_rms < 2.0  # measured 3.14 µm, 1.03 µm
    assert val_rms < 0.5 * const_rms
    assert errors(model, sweep)[1] < 1.0  # measured 0.64 µm
    assert model.b[0] == 0.0 and len(model.a) == 5 and len(model.b) == 5  # nk = 1: b0 = 0


def test_pi_on_the_plant(sweep, validation):
    est = PIEstimator().fit(*sweep)  # 200 plays, RLS, thresholds up to half the span
    assert est.thresholds_[0] == 0.0 and est.thresholds_[-1] < 0.5 * np.ptp(sweep[0])
    fit_max, fit_rms = errors(est.model_, sweep)
    _, const_fit_rms = constant_errors(sweep, sweep)
    assert fit_max < 10.0 and fit_rms < 0.25 * const_fit_rms  # measured 8.0 µm, 1.47 µm
    # A property of the model, not a figure of the baseline's: with non-negative weights (the
    # classical condition) the PI model is monotone along a rising input, so invertible.
    monotone = PIEstimator(method="nnls").fit(*sweep)
    assert np.all(monotone.weights_ >= 0.0)
    rising = np.linspace(float(np.min(sweep[0])), float(np.max(sweep[0])), 500)
    assert np.all(np.diff(monotone.model_.simulate(rising)) >= -1e-12)


def test_pi_rls_converges_to_least_squares_and_the_alternatives_fit_alike(sweep):
    u, y = sweep
    by_rls = PIEstimator(method="rls").fit(u, y).simulate(u)
    by_lstsq = PIEstimator(method="lstsq").fit(u, y).simulate(u)
    rms = lambda s: float(np.sqrt(np.mean((s - y) ** 2)))  # noqa: E731
    # 200 near-collinear plays: many weight vectors fit alike, so compare fits, not weights
    assert abs(rms(by_rls) - rms(by_lstsq)) < 0.01 and np.max(np.abs(by_rls - by_lstsq)) < 2.0
    for method in ("ridge", "nnls"):
        other = PIEstimator(method=method).fit(u, y)
        assert abs(rms(other.simulate(u)) - rms(by_rls)) < 0.5  # measured 1.47 / 1.56 / 1.86 µm
    assert np.all(PIEstimator(method="nnls").fit(u, y).weights_ >= 0.0)


# ---------------------------------------------------------------------- exact recovery on model data


def test_arx_recovers_an_exact_arx_system():
    rng = np.random.default_rng(1)
    u = rng.uniform(0, 10, 2000)
    truth = ARXModel(b=(0.0, 0.5, -0.2), a=(1.0, -1.2, 0.5), offset=0.3)
    model = ARXEstimator(na=2, nb=2, nk=1, sensor_offset=False).fit(u, truth.simulate(u)).model_
    np.testing.assert_allclose(model.a, truth.a, atol=1e-10)
    np.testing.assert_allclose(model.b, truth.b, atol=1e-10)
    assert model.offset == pytest.approx(truth.offset, abs=1e-9)


def test_arx_recovers_a_sensor_offset():
    """A sensor that reads 5 µm at rest: the free run starts there, not at 0 (a constant on the output)."""
    rng = np.random.default_rng(2)
    u = rng.uniform(0, 10, 2000)
    truth = ARXModel(b=(0.0, 0.5, -0.2), a=(1.0, -1.2, 0.5), output_offset=5.0)
    model = ARXEstimator(na=2, nb=2, nk=1).fit(u, truth.simulate(u)).model_
    np.testing.assert_allclose(model.a, truth.a, atol=1e-10)
    np.testing.assert_allclose(model.b, truth.b, atol=1e-10)
    assert model.output_offset == pytest.approx(5.0, abs=1e-12) and model.offset == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(model.simulate(u), truth.simulate(u), atol=1e-9)


@pytest.mark.parametrize("method", ["rls", "lstsq", "ridge", "nnls"])
def test_pi_recovers_exact_pi_weights(method):
    t = np.arange(3000)
    u = 4.0 + 3.0 * np.exp(-t / 1500) * np.sin(2 * np.pi * t / (60 + t / 50))
    r = np.arange(5) * (0.5 * np.ptp(u) / 5)  # the estimator's placement
    truth = PIModel(tuple(r), (1.0, 0.8, 0.5, 0.3, 0.2), bias=-1.5)
    est = PIEstimator(n_operators=5, method=method, ridge_alpha=1e-9).fit(u, truth.simulate(u))
    np.testing.assert_allclose(est.thresholds_, r)
    np.testing.assert_allclose(est.weights_, truth.weights, atol=1e-4)
    assert est.bias_ == pytest.approx(truth.bias, abs=1e-4)


def test_rls_tends_to_batch_least_squares():
    rng = np.random.default_rng(2)
    phi, theta = rng.normal(size=(500, 4)), np.array([1.0, -2.0, 0.5, 3.0])
    y = phi @ theta + 0.01 * rng.normal(size=500)
    np.testing.assert_allclose(rls(phi, y), np.linalg.lstsq(phi, y, rcond=None)[0], atol=1e-6)
    # a forgetting factor < 1 still converges on a time-invariant system
    np.testing.assert_allclose(rls(phi, y, forgetting=0.99), theta, atol=0.01)


# ---------------------------------------------------------------------- models


def test_pi_model_invert_round_trip():
    r = tuple(np.linspace(0.0, 3.0, 200, endpoint=False))
    weights = tuple(5.0 * np.exp(-np.linspace(0, 4, 200)) / 40)  # positive: invertible
    model = PIModel(r, weights, bias=2.0)
    y = model.simulate(design("xt_validation", {"n_pulses": 0}, FS).samples)
    assert np.max(np.abs(model.simulate(model.invert(y)) - y)) < 1e-9
    with pytest.raises(ValueError, match="not invertible"):
        PIModel((0.0, 1.0), (1.0, -2.0)).invert(y)


def test_models_validate_their_fields():
    with pytest.raises(ValueError, match="thresholds, weights: equal-length"):
        PIModel((0.0, 1.0), (1.0,))
    with pytest.raises(ValueError, match="thresholds: must be >= 0"):
        PIModel((-1.0,), (1.0,))
    with pytest.raises(ValueError, match="a: the first denominator coefficient must be 1"):
        ARXModel(b=(0.0, 1.0), a=(2.0, 0.5))
    with pytest.raises(ValueError, match="offset: coefficients must be finite|b, a, offset"):
        ARXModel(b=(1.0,), offset=float("inf"))


def test_arx_free_run_is_the_difference_equation_from_rest():
    model = ARXModel(b=(0.0, 0.5, 0.1), a=(1.0, -0.6, 0.08), offset=0.2)
    u = np.sin(np.arange(50) / 3.0)
    y = np.zeros(50)
    for k in range(50):
        past = lambda s, i: s[k - i] if k - i >= 0 else 0.0  # noqa: E731
        y[k] = 0.6 * past(y, 1) - 0.08 * past(y, 2) + 0.5 * past(u, 1) + 0.1 * past(u, 2) + 0.2
    np.testing.assert_allclose(model.simulate(u), y, atol=1e-13)
    assert model.dc_gain == pytest.approx(0.6 / 0.48)


def test_the_pi_procedure_keeps_the_candidate_with_the_lowest_held_out_error_paper_setting_included():
    """issue 11: the PI baseline at its best — every candidate fitted on the same records and
    scored on the held-out one; the paper's RLS setting is one of them; the lowest wins."""
    from piezolab.datasets import make_dataset
    from piezolab.identify.procedure import PI_GRID, identify

    t = np.arange(6000)
    u = 4.0 + 3.0 * np.exp(-t / 3000) * np.sin(2 * np.pi * t / (60 + t / 50))
    truth = PIModel((0.0, 0.4, 0.9), (1.0, 0.6, 0.3), bias=0.5)
    held_u = 4.0 + 2.5 * np.sin(2 * np.pi * t[:3000] / 400)
    sweep = make_dataset(u, truth.simulate(u), 30000.0, name="sweep")
    heldout = make_dataset(held_u, truth.simulate(held_u), 30000.0, name="heldout")
    result = identify("pi", sweep=sweep, heldout=heldout)
    rows = result.report["candidates"]
    assert len(rows) == 1 + len(PI_GRID["n_operators"]) * len(PI_GRID["threshold_fraction"])
    assert {"method": "rls", "n_operators": 200} in [{k: r[k] for k in ("method", "n_operators")} for r in rows]
    best = min(rows, key=lambda r: r["heldout_max_err_um"])
    assert result.report["selected"] == {k: v for k, v in best.items() if not k.startswith("heldout")}
    assert result.model.fitted_on["procedure"]["selection"]["chosen"] == result.report["selected"]
    scored = float(np.max(np.abs(result.model.simulate(held_u) - truth.simulate(held_u))))
    assert scored == pytest.approx(best["heldout_max_err_um"])
    # options given: one model as asked, no selection
    assert "candidates" not in identify("pi", sweep=sweep, heldout=heldout, options={"n_operators": 5}).report
