"""The per-sample blocks of the discretised Preisach models and their flat form (piezolab.control._stepping).

:func:`block_for` turns a :class:`PreisachHysteresis` / :class:`PreisachInverse` into a block
stepped by the models' own kernels (``kp_step`` / ``kp_inverse_step``), so a path stepped
sample by sample is ``simulate``'s bit for bit; :func:`flat_hysteresis` packs it for the
compiled loops (kinds ``PREISACH_FORWARD`` / ``PREISACH_INVERSE``), whose
:func:`_hysteresis_step` gives the block's outputs bit for bit, and whose back-calculation
(:func:`_solve_input`) of a Preisach inverse is the forward step, exact. The controllers
built on a Preisach sandwich are checked compiled against Python in
tests/unit/test_controller_suite.py and tests/unit/test_compiled_loop.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from piezolab.control import _stepping as S
from piezolab.control._stepping import block_for, flat_hysteresis
from piezolab.hysteresis import kp_inverse_step, kp_step
from piezolab.models.hysteresis_models import PreisachHysteresis, PreisachInverse

LEVELS = np.linspace(0.0, 9.0, 8)[:-1]  # M = 7 levels, 28 hysterons
WIDTH = float(LEVELS[1] - LEVELS[0])  # the ramps span one grid cell: a continuous, piecewise-linear output


def preisach(seed: int = 3, scale: float = 2.5) -> PreisachHysteresis:
    """Non-negative weights from a seeded rng, p0 = 0.5: strictly increasing, so its inverse is exact."""
    weights = np.random.default_rng(seed).uniform(0.0, scale, len(LEVELS) * (len(LEVELS) + 1) // 2)
    return PreisachHysteresis(tuple(LEVELS), WIDTH, tuple(float(w) for w in weights), 0.5)


def _path(n: int = 4000, seed: int = 0) -> np.ndarray:
    """Over and beyond the grid [0, 9], with reversals at every scale (minor loops, wiped-out memory)."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    return 4.5 + 5.5 * np.sin(k / 400.0) * np.cos(k / 97.0) + np.cumsum(rng.standard_normal(n)) * 0.02


def _stepped(block, path) -> np.ndarray:
    return np.array([block.step(float(v)) for v in path])


def same(a, b) -> bool:
    return np.asarray(a, dtype=np.float64).tobytes() == np.asarray(b, dtype=np.float64).tobytes()


def test_the_forward_block_is_simulate_bit_for_bit():
    h, w1 = preisach(), _path()
    block = block_for(h)
    assert same(_stepped(block, w1), h.simulate(w1))
    block.reset()  # back to rest: the same path gives the same outputs
    assert same(_stepped(block, w1), h.simulate(w1))


def test_the_inverse_block_is_simulate_bit_for_bit_and_inverts_the_forward():
    h = preisach()
    inv = h.inverse()
    assert isinstance(inv, PreisachInverse)
    w1 = _path()
    w2 = h.simulate(w1)
    block = block_for(inv)
    back = _stepped(block, w2)
    assert same(back, inv.simulate(w2))
    assert np.max(np.abs(back - w1)) < 1e-9
    block.reset()
    assert same(_stepped(block, w2), back)


def test_the_kind_codes_of_the_earlier_families_are_unchanged():
    # Built controllers hold these codes in their I_CFG slot: the new family takes new numbers.
    assert (S.BW_FORWARD, S.BW_INVERSE, S.GPI_FORWARD, S.GPI_INVERSE, S.NN) == (1, 2, 3, 4, 5)
    assert (S.PREISACH_FORWARD, S.PREISACH_INVERSE) == (6, 7)


@pytest.mark.parametrize("inverse", [False, True], ids=["forward", "inverse"])
def test_the_flat_form_steps_as_the_block_bit_for_bit(inverse):
    h = preisach()
    model = h.inverse() if inverse else h
    path = h.simulate(_path()) if inverse else _path()
    block = block_for(model)
    kind, p, s, lay = flat_hysteresis(block)
    m = len(LEVELS)
    assert kind == (S.PREISACH_INVERSE if inverse else S.PREISACH_FORWARD)
    assert lay.tolist() == [m] and s.tolist() == [0.0] * (m * (m + 1) // 2)
    assert same(p, np.r_[0.5, WIDTH, LEVELS, model.weights])
    flat_out = np.array([S._hysteresis_step(kind, p, s, lay, float(x)) for x in path])
    assert same(flat_out, _stepped(block, path))
    assert same(s, block.s)  # the same hysteron states at the end
    # packed mid-path, the flat form continues where the block is (its state is copied, not shared)
    block.reset()
    half = len(path) // 2
    _stepped(block, path[:half])
    kind, p, s, lay = flat_hysteresis(block)
    rest = np.array([S._hysteresis_step(kind, p, s, lay, float(x)) for x in path[half:]])
    assert same(rest, _stepped(block, path[half:]))


def test_the_back_calculation_of_the_inverse_is_the_forward_step_exactly():
    # A clamped IMC sample: Ĥ⁻¹ was stepped from ``saved`` with s2 and must be re-taken to give the clamped s1.
    h = preisach()
    kind, p, s, lay = flat_hysteresis(block_for(h.inverse()))
    for x in h.simulate(_path(1500)):
        S._hysteresis_step(kind, p, s, lay, float(x))
    saved = s.copy()
    s2 = float(h.simulate(_path(1500))[-1]) + 3.0
    s1_demanded = S._hysteresis_step(kind, p, s, lay, s2)
    for s1 in (s1_demanded - 2.0, s1_demanded - 1e-3, 0.0, s1_demanded + 5.0):
        x = S._solve_input(kind, p, s, saved, lay, s1, s2, s1_demanded)
        # the input is the forward operator's output at s1 from the saved states, and the states are where s1 takes them
        forward = saved.copy()
        assert x == kp_step(LEVELS, WIDTH, np.asarray(h.weights), 0.5, forward, s1)
        assert same(s, forward)
        again = saved.copy()
        assert abs(kp_inverse_step(LEVELS, WIDTH, np.asarray(h.weights), 0.5, again, x) - s1) < 1e-9
