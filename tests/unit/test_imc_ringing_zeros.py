"""The IMC's L̂⁻¹ drops ringing zeros (Re z < 0 near the unit circle) as it drops non-minimum-phase ones,
and the stored reference is shaped so that what is dropped costs no phase (ZPETC)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.signal import lfilter

from piezolab.control.base import controller_from_json
from piezolab.control.feedforward import FeedforwardPID
from piezolab.control.imc import RINGING_RADIUS, IMCController, ModelChain, approximate_inverse, zero_phase_reference
from piezolab.models import SandwichModel
from piezolab.models.hysteresis_models import BoucWenHysteresis
from piezolab.models.lti import LTIModel
from piezolab.plants.xt_stage import XT_AXES
from piezolab.signals import design
REF = design("xt_reference", {}, 30000.0).samples


def model_loop(controller, plant_model: SandwichModel, reference) -> np.ndarray:
    """The controller against a noise-free model as the plant (no DAC): y(k) before u(k)."""
    plant, y, out = ModelChain(plant_model), 0.0, np.empty(len(reference))
    for k, r in enumerate(reference):
        out[k] = y
        y = plant.step(controller.step(y, float(r)))
    return out


def _model(zeros, poles=(0.6,), delay=1, gain=0.4):
    b = gain * np.real(np.poly(zeros)) if len(zeros) else np.array([gain])
    return LTIModel(tuple([0.0] * delay + list(b)), tuple(np.real(np.poly(poles))))


@pytest.mark.parametrize(("zeros", "dropped"), [
    ((-0.98,), (-0.98,)),                  # rings for ~200 samples: dropped
    ((-0.3,), ()),                         # decays fast: kept, the inverse stays exact
    ((0.95,), ()),                         # slow but not alternating: kept
    ((1.4,), (1.4,)),                      # non-minimum phase: dropped (XT eq. 28)
    ((-0.24 + 0.46j, -0.24 - 0.46j), ()),  # |z| 0.52: kept
    ((-0.98, 0.5), (-0.98,)),
])
def test_ringing_and_non_minimum_phase_zeros_are_dropped_and_the_static_gain_kept(zeros, dropped):
    model = _model(zeros)
    inverse = approximate_inverse(model)
    assert sorted(np.round(np.real(inverse.dropped_zeros), 6)) == sorted(np.round(np.real(dropped), 6))
    # L(1) · L⁻¹(1) = 1 whatever was dropped
    l_dc = sum(model.b) / sum(model.a)
    inv_dc = sum(inverse.b) / sum(inverse.a)
    assert l_dc * inv_dc == pytest.approx(1.0, rel=1e-12)
    # the inverse's poles (the kept zeros) all decay without ringing slower than the radius
    poles = np.roots(inverse.a) if len(inverse.a) > 1 else np.empty(0)
    assert np.all(np.abs(poles) < 1.0)
    assert not np.any((poles.real < 0) & (np.abs(poles) > RINGING_RADIUS))


def test_with_nothing_dropped_the_inverse_undoes_the_model_exactly_up_to_its_delay():
    model = _model((-0.3, 0.8), poles=(0.5, 0.9), delay=2)
    inverse = approximate_inverse(model)
    u = np.sin(np.linspace(0, 30, 500))
    y = lfilter(model.b, model.a, u)
    back = lfilter(inverse.b, inverse.a, y[inverse.delay:])
    assert np.allclose(back, u[: len(back)], atol=1e-9)


# --------------------------------------------------------------------------- ZPETC on the stored reference


def test_zero_phase_reference_makes_the_dropped_part_zero_phase_with_unit_dc_gain():
    zeros = (-0.9, 1.5, 0.4 + 1.2j, 0.4 - 1.2j)
    b_out = np.real(np.poly(zeros))  # B′_out(z⁻¹) = Π(1 − z_i z⁻¹), causal
    k = np.arange(4000)
    r = np.sin(2 * np.pi * k / 97.0)
    shaped = zero_phase_reference(r, zeros)
    through = lfilter(b_out / np.sum(b_out), 1.0, shaped)  # what the dropped part does to it
    inner = slice(100, 3900)
    # zero phase: the result is the reference scaled, not shifted
    gain = np.dot(through[inner], r[inner]) / np.dot(r[inner], r[inner])
    assert gain > 0
    assert np.max(np.abs(through[inner] - gain * r[inner])) < 1e-9
    # a constant reference (and the DC gain) is left alone, the end held
    assert np.allclose(zero_phase_reference(np.full(50, 3.25), zeros), 3.25, atol=1e-12)
    assert zero_phase_reference(r, ()) is not r and np.array_equal(zero_phase_reference(r, ()), r)


def _ringing_xt_model() -> SandwichModel:
    """PLANT.md's X sandwich with L2's numerator given a ringing zero at −0.9 (static gain kept)."""
    a = XT_AXES["x"]
    h = BoucWenHysteresis(a.d, a.alpha, a.beta, a.gamma)
    g = (a.e1 + a.e2) / 1.9
    return SandwichModel(LTIModel((0.0, a.b1), (1.0, -a.a1, -a.a2)), h,
                         LTIModel((0.0, g, 0.9 * g), (1.0, -a.c1, -a.c2)), h.inverse())


@pytest.mark.parametrize("mode", ["zpetc", "gain"])
def test_imc_on_its_own_model_tracks_through_the_dropped_zero_as_its_mode_says(mode):
    """Plant = model (d_m = 0): y = Z(r̃), Z = B′_out(z⁻¹)/B′_out(1) the dropped part and r̃ the
    stored reference as the mode shapes it (ZPETC: Z·adjoint is zero phase; eq. 28: a lag)."""
    model = _ringing_xt_model()
    assert approximate_inverse(model.l2).dropped_zeros == pytest.approx((-0.9,))
    controller = IMCController(model, reference=REF, dropped_zeros=mode)
    y = model_loop(controller, model, REF)
    shaped = zero_phase_reference(REF, (-0.9,)) if mode == "zpetc" else REF
    expected = lfilter(np.array([1.0, 0.9]) / 1.9, 1.0, shaped)  # the causal dropped part on r̃
    after = slice(300, None)  # the start from rest saturates for two samples
    assert np.max(np.abs(y[after] - expected[after])) < 1e-9
    if mode == "zpetc":  # so it follows the reference itself to the zero-phase filter's error (0.002 µm)
        assert np.max(np.abs(y[after] - REF[after])) < 0.005
    assert controller_from_json(json.loads(json.dumps(controller.to_json()))).dropped_zeros == mode


def test_an_unknown_dropped_zeros_mode_is_refused_naming_the_field():
    with pytest.raises(ValueError, match=r"imc\.dropped_zeros"):
        IMCController(_ringing_xt_model(), dropped_zeros="drop")
    with pytest.raises(ValueError, match=r"ff_pid\.dropped_zeros"):
        FeedforwardPID(_ringing_xt_model(), kp=0.1, dropped_zeros="drop")
