"""The generalised PI's memory at rest ρ: plays started at ρ·rᵢ (an asymmetric hysteresis).

A play whose loading and unloading thresholds differ, z ∈ [x − r(1+a), x + r(1−a)] from
z = 0, is the symmetric play of half-width r started at a·r and shifted by a·r. Plays
started at 0 cannot follow such a stage's first rise from rest; with ρ they can. These
tests pin the model (zero at rest, exact inverse, per-sample form = simulate, JSON) and
the estimators (the fit finds ρ of an asymmetric PI path written here from its definition).
"""

from __future__ import annotations

import numpy as np
import pytest

from piezolab.control._stepping import block_for
from piezolab.identify.hysteresis_fit import GeneralizedPI
from piezolab.models import model_from_json
from piezolab.models.hysteresis_models import GeneralizedPIHysteresis, GeneralizedPIInverse

THRESHOLDS = (0.4, 1.1, 1.9, 2.8)
WEIGHTS = (0.3, 0.2, 0.15, 0.1)


def _model(rho: float) -> GeneralizedPIHysteresis:
    return GeneralizedPIHysteresis(THRESHOLDS, WEIGHTS, 0.6, (0.03, -0.004), 8.0, None, rho)


def _path(n: int = 6000, seed: int = 0) -> np.ndarray:
    """A wandering path from rest (0) with reversals inside 0…8."""
    rng = np.random.default_rng(seed)
    turns = np.r_[0.0, rng.uniform(0.0, 8.0, 24)]
    return np.concatenate([np.linspace(a, b, n // 24, endpoint=False) for a, b in zip(turns[:-1], turns[1:])])


def _asymmetric_pi(x: np.ndarray, r: np.ndarray, a: float, w: np.ndarray, p0: float) -> np.ndarray:
    """p0·x + Σ wᵢ zᵢ with zᵢ ∈ [x − rᵢ(1+a), x + rᵢ(1−a)], zᵢ = 0 before the path (by definition, a loop)."""
    z = np.zeros(len(r))
    out = np.empty(len(x))
    for k, xk in enumerate(x):
        z = np.minimum(np.maximum(z, xk - r * (1 + a)), xk + r * (1 - a))
        out[k] = p0 * xk + w @ z
    return out


@pytest.mark.parametrize("rho", [-0.8, -0.3, 0.0, 0.45, 1.0])
def test_the_model_is_zero_at_rest_and_its_inverse_exact(rho):
    h = _model(rho)
    x = _path()
    assert h.simulate(np.zeros(5)).tolist() == [0.0] * 5
    assert np.max(np.abs(h.inverse().simulate(h.simulate(x)) - x)) < 1e-9


@pytest.mark.parametrize("rho", [-0.6, 0.0, 0.7])
def test_the_per_sample_blocks_step_as_simulate_and_reset_to_the_memory_at_rest(rho):
    h = _model(rho)
    x = _path(seed=1)
    for model, path in ((h, x), (h.inverse(), h.simulate(x))):
        block = block_for(model)
        first = np.array([block.step(float(v)) for v in path])
        block.reset()
        again = np.array([block.step(float(v)) for v in path])
        assert np.max(np.abs(first - model.simulate(path))) < 1e-9
        assert first.tobytes() == again.tobytes()


def test_rest_memory_round_trips_and_is_checked():
    for model in (_model(0.45), _model(0.45).inverse()):
        back = model_from_json(model.to_json())
        assert back == model and back.rest_memory == 0.45
    old = _model(0.0).to_json()
    del old["params"]["rest_memory"]  # a model saved before ρ existed: the demagnetised state
    assert model_from_json(old).rest_memory == 0.0
    with pytest.raises(ValueError, match="rest_memory"):
        _model(1.5)
    with pytest.raises(ValueError, match="rest_memory"):
        GeneralizedPIInverse(THRESHOLDS, WEIGHTS, 0.6, (0.0,), 8.0, None, -2.0)


def test_the_fit_finds_the_memory_of_an_asymmetric_pi_and_follows_it():
    r, w, a = np.array([0.5, 1.2, 2.0, 2.9]), np.array([0.35, 0.25, 0.2, 0.1]), 0.35
    records = [_path(seed=s) for s in (2, 3)]
    targets = [_asymmetric_pi(x, r, a, w, 0.5) for x in records]
    held = _path(seed=4)
    held_target = _asymmetric_pi(held, r, a, w, 0.5)
    fitted = GeneralizedPI(n_operators=40, degree=1).fit(records, targets)
    plain = GeneralizedPI(n_operators=40, degree=1, fit_rest_memory=False).fit(records, targets)
    assert fitted.model_.rest_memory == pytest.approx(a, abs=0.05)
    assert plain.model_.rest_memory == 0.0
    err = lambda est: float(np.max(np.abs(est.model_.simulate(held) - held_target)))  # noqa: E731
    # the memory at rest is what lets the fit follow the first rise: a property, not a margin
    assert err(fitted) < 0.5 * err(plain)
    assert err(fitted) < 0.02 * float(np.ptp(held_target))
