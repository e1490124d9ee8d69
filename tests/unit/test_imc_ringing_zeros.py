"""The IMC's L̂⁻¹ drops ringing zeros (Re z < 0 near the unit circle) as it drops non-minimum-phase ones."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter

from piezolab.control.imc import RINGING_RADIUS, approximate_inverse
from piezolab.models.lti import LTIModel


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
