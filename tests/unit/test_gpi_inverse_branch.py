"""A controller's Ĥ⁻¹ of a generalised-PI model whose output polynomial turns over.

An identified g(v) = v + V Σ cⱼ (v/V)^(j+1) can have g' = 0 inside the range an IMC's
target reaches (a zoo member's model had c = (0.89, −0.16): g rises only up to
v ≈ 0.22). Newton then had no root and the IMC stopped on "the inverse model returned
NaN". Per sample, the inverse now takes v on g's increasing branch through 0, saturated
at its end, and the controller's own anti-windup handles the rest.
"""

from __future__ import annotations

import numpy as np

from piezolab.control._stepping import _poly_out, block_for
from piezolab.control.imc import IMCController
from piezolab.models.hysteresis_models import GeneralizedPIHysteresis
from piezolab.models.lti import LTIModel
from piezolab.models.sandwich import SandwichModel

COEFS = (0.8918723837698062, -0.1602968641291991)
SCALE = 0.051946167052440144
THRESHOLDS = (0.004, 0.008, 0.012)
WEIGHTS = (0.97, 1.04, 0.0)


def _turning_model() -> GeneralizedPIHysteresis:
    return GeneralizedPIHysteresis(THRESHOLDS, WEIGHTS, 1.0, COEFS, SCALE)


def test_inside_the_branch_the_per_sample_inverse_is_the_models_inverse():
    h = _turning_model()
    w1 = 0.02 + 0.015 * np.sin(np.linspace(0, 12, 400))
    w2 = h.simulate(w1)
    block = block_for(h.inverse())
    block.reset()
    back = np.array([block.step(float(x)) for x in w2])
    assert np.allclose(back, w1, atol=1e-9)
    assert np.allclose(h.inverse().simulate(w2), w1, atol=1e-9)


def test_beyond_the_branch_the_inverse_saturates_at_its_end_instead_of_nan():
    h = _turning_model()
    v = np.linspace(-0.03, 0.3, 30001)
    g = np.array([_poly_out(x, np.asarray(COEFS), SCALE) for x in v])
    g_top = g[np.argmax(g)]  # the most g gives on its branch through 0 (≈ 0.4185 at v ≈ 0.218)
    block = block_for(h.inverse())
    ends = []
    for target in (1.0, 10.0, 1e6):
        block.reset()
        ends.append(block.step(target))
    assert np.all(np.isfinite(ends)) and ends[0] == ends[1] == ends[2]
    # the command found gives the branch's largest output: the nearest the model can reach
    assert abs(h.simulate(np.array([ends[0]]))[-1] - g_top) < 1e-6
    block.reset()
    assert np.isfinite(block.step(-1e6))


def test_an_imc_on_such_a_model_saturates_its_command_and_never_returns_nan():
    model = SandwichModel(LTIModel((0.0, 0.01)), _turning_model(), LTIModel((0.0, 60.0)))
    reference = np.full(2000, 40.0)  # beyond what the model's g can give (g ≤ 0.42 → ŷ ≤ 25 µm)
    imc = IMCController(model, a_f=0.355, reference=reference)
    y = 0.0
    commands = []
    for k in range(2000):
        u = imc.step(y, reference[k])
        commands.append(u)
        y = 0.9 * y + 0.1 * 2.5 * u  # a plant that can reach 25 µm
    assert np.all(np.isfinite(commands)) and min(commands) >= 0.0 and max(commands) <= 10.0
    assert np.ptp(commands[-200:]) < 1e-6  # it holds the command that gives the model's largest output
