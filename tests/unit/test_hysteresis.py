"""Properties of the hysteresis operators (piezolab.hysteresis)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from piezolab.hysteresis import (
    backlash_inverse,
    bouc_wen,
    elementary_hysteresis,
    pi_inverse,
    pi_inverse_parameters,
    pi_operator,
    play,
)
from piezolab.plants import make_plant
from piezolab.plants.xt_stage import XT_AXES

values = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)
paths = st.lists(values, min_size=1, max_size=60).map(np.array)
radii = st.floats(0.0, 5.0, allow_nan=False)
radius_lists = st.lists(radii, min_size=1, max_size=6).map(np.array)
# a move is 0 or resolvable: a step of 1e-157 vanishes in y + r − r, so no operator can see it
moves = st.one_of(st.just(0.0), st.floats(1e-3, 5.0), st.floats(-5.0, -1e-3))
stepped_paths = st.lists(moves, min_size=1, max_size=60).map(lambda s: np.cumsum(s))
checked = settings(max_examples=100, deadline=None)  # the first call loads numba's cache


def densify(x: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """The same path with m points on each monotone piece between samples; original indices."""
    t = np.arange(1, m + 1) / (m + 1)
    pieces = [x[:1]]
    for a, b in zip(x[:-1], x[1:]):
        inner = np.clip(a + (b - a) * t, min(a, b), max(a, b))
        pieces += [inner, [b]]
    return np.concatenate(pieces), np.arange(len(x)) * (m + 1)


# ---------------------------------------------------------------------- play


@checked
@given(paths, radius_lists, values)
def test_play_stays_within_r_of_the_input(x, r, y0):
    y = play(x, r, y0)
    assert y.shape == (len(x), len(r))
    tol = 1e-12 * (1 + np.abs(x)[:, None] + r)
    assert np.all(y >= x[:, None] - r - tol) and np.all(y <= x[:, None] + r + tol)


@checked
@given(paths, radius_lists)
def test_play_vectorised_over_thresholds_equals_one_at_a_time(x, r):
    y = play(x, r)
    for j, rj in enumerate(r):
        single = play(x, float(rj))
        assert single.shape == (len(x),)
        np.testing.assert_array_equal(y[:, j], single)


@checked
@given(paths, radius_lists, st.integers(1, 5))
def test_play_is_rate_independent(x, r, m):
    dense, original = densify(x, m)
    np.testing.assert_array_equal(play(dense, r)[original], play(x, r))


@checked
@given(paths, radii)
def test_play_of_a_monotone_input_is_the_shifted_input(x, r):
    rising, falling = np.sort(x), np.sort(x)[::-1]
    np.testing.assert_array_equal(play(rising, r, rising[0] - r), rising - r)
    np.testing.assert_array_equal(play(falling, r, falling[0] + r), falling + r)


def test_play_zero_threshold_is_identity_and_holds_inside_the_band():
    x = np.array([0.0, 2.0, 1.5, 1.0, 0.5, 3.0])
    np.testing.assert_array_equal(play(x, 0.0), x)
    np.testing.assert_array_equal(play(x, 0.5), [0.0, 1.5, 1.5, 1.5, 1.0, 2.5])


def test_play_rejects_bad_input():
    with pytest.raises(ValueError, match="r: thresholds must be finite and >= 0"):
        play([0.0, 1.0], [-1.0])
    with pytest.raises(ValueError, match="x: samples must be finite"):
        play([0.0, np.nan], 1.0)
    with pytest.raises(ValueError, match="x: a 1-D sampled path"):
        play(np.zeros((3, 2)), 1.0)


# ---------------------------------------------------------------------- backlash inverse


@checked
@given(paths, radius_lists)
def test_play_after_backlash_inverse_is_identity(y, r):
    x = backlash_inverse(y, r)
    tol = 1e-12 * (1 + np.abs(y).max() + r.max())
    replay = np.column_stack([play(x[:, j], float(rj), y[0]) for j, rj in enumerate(r)])
    np.testing.assert_allclose(replay, np.repeat(y[:, None], len(r), axis=1), atol=tol)


@checked
@given(stepped_paths, radii, st.floats(-1.0, 1.0))
def test_backlash_inverse_after_play_is_identity_on_admissible_inputs(z, r, start):
    # The admissible inputs are those the backlash inverse produces: the input crosses
    # the dead band at once whenever it reverses (and never creeps inside it).
    x0 = z[0] + start * r
    x = backlash_inverse(z, r, z[0], x0)
    y = play(x, r, z[0])
    tol = 1e-12 * (1 + np.abs(z).max() + r)
    np.testing.assert_allclose(backlash_inverse(y, r, z[0], x0), x, atol=tol)


@checked
@given(paths, radius_lists, st.integers(1, 5))
def test_backlash_inverse_is_rate_independent(y, r, m):
    dense, original = densify(y, m)
    np.testing.assert_array_equal(backlash_inverse(dense, r)[original], backlash_inverse(y, r))


def test_backlash_inverse_holds_when_the_output_holds():
    x = backlash_inverse(np.array([0.0, 1.0, 1.0, 0.5, 0.5, 2.0]), 0.25)
    np.testing.assert_array_equal(x, [0.0, 1.25, 1.25, 0.25, 0.25, 2.25])


# ---------------------------------------------------------------------- elementary operator (CC eq. 17)


def turning_points(x: np.ndarray, x0: float) -> list[int]:
    """For each k, the index into [x0, *x] of the latest extremum before k (0 = x0)."""
    path = np.concatenate([[x0], x])
    latest, direction, out = 0, 0.0, []
    for k in range(1, len(path)):
        step = np.sign(path[k] - path[k - 1])
        if step != 0 and step != direction:
            latest, direction = k - 1, step
        out.append((latest, direction))
    return out


@checked
@given(paths, values, values)
def test_elementary_operator_remembers_the_last_extremum(x, x0, f0):
    f = elementary_hysteresis(x, x0, f0)
    path, out = np.concatenate([[x0], x]), np.concatenate([[f0], f])
    for k, (e, s) in enumerate(turning_points(x, x0), start=1):
        if s == 0:  # the input has not moved yet
            assert out[k] == f0
            continue
        expected = out[e] + s * (path[k] - path[e]) ** 2
        assert out[k] == pytest.approx(expected, rel=1e-12, abs=1e-12)


@checked
@given(paths, values)
def test_elementary_operator_is_continuous(x, x0):
    # On [−A, A] the output moves by at most 4A·|Δx| per step (and exactly ±Δx² at a reversal).
    f = elementary_hysteresis(x, x0, 0.0)
    path, out = np.concatenate([[x0], x]), np.concatenate([[0.0], f])
    a = np.abs(path).max()
    assert np.all(np.abs(np.diff(out)) <= 4 * a * np.abs(np.diff(path)) + 1e-9)


@checked
@given(paths, values, st.integers(1, 5))
def test_elementary_operator_is_rate_independent(x, x0, m):
    dense, original = densify(np.concatenate([[x0], x]), m)
    np.testing.assert_array_equal(elementary_hysteresis(dense, x0)[original[1:]], elementary_hysteresis(x, x0))


def test_elementary_operator_example():
    # rising from 0: x²; falling from x_e = 2 (f = 4): 4 − (2 − x)²; rising again from 0.
    f = elementary_hysteresis(np.array([1.0, 2.0, 1.0, 0.0, 0.0, 1.5]))
    np.testing.assert_array_equal(f, [1.0, 4.0, 3.0, 0.0, 0.0, 2.25])


# ---------------------------------------------------------------------- Bouc–Wen


def test_bouc_wen_block_matches_the_plant():
    """The models' Bouc–Wen integrator and the plant's are written apart (they share no code):
    on the plant's own record they agree to rounding."""
    plant = make_plant("xt-stage", seed=0)
    t = np.arange(3000) / 30000.0
    u = 5.0 + 4.0 * np.sin(2 * np.pi * 40 * t) * np.exp(-20 * t)
    record = plant.run(np.column_stack([u, u]))
    for axis, p in XT_AXES.items():
        w1 = np.concatenate([[0.0], record.columns[f"{axis}.w1"]])  # from rest at w1 = 0
        w2 = bouc_wen(w1, p.d, p.alpha, p.beta, p.gamma)[1:]
        np.testing.assert_allclose(w2, record.columns[f"{axis}.w2"], rtol=0, atol=1e-10)


def test_bouc_wen_models_and_plants_share_no_code():
    import piezolab.control._stepping as stepping
    import piezolab.hysteresis as hysteresis
    import piezolab.models.hysteresis_models as models
    from piezolab.plants import _kernels

    for module in (hysteresis, models, stepping):
        assert _kernels.bouc_wen_step not in vars(module).values(), module.__name__


# The compiled co-located loop steps the simulated plants' kernels beside the controller (the
# stage's hot path for a simulated stage): the two control modules that may import them.
MAY_IMPORT_PLANTS = {"piezolab/control/compiled.py", "piezolab/control/_compiled.py"}


def test_identification_models_and_controllers_do_not_import_the_plants():
    """What a method knows of a stage comes from its records: no estimator, model or controller
    reads a plant's parameters or code (a constant matching a reference plant is a defect)."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    offenders = []
    for package in ("identify", "models", "control"):
        for path in sorted((root / "piezolab" / package).rglob("*.py")):
            name = path.relative_to(root).as_posix()
            if name in MAY_IMPORT_PLANTS:
                continue
            for node in ast.walk(ast.parse(path.read_text())):
                modules = ([node.module or ""] if isinstance(node, ast.ImportFrom)
                           else [alias.name for alias in node.names] if isinstance(node, ast.Import) else [])
                offenders += [f"{name}:{node.lineno} {module}" for module in modules
                              if module == "piezolab.plants" or module.startswith("piezolab.plants.")]
    assert not offenders, offenders


@checked
@given(st.lists(st.floats(0.0, 3.0), min_size=2, max_size=40).map(np.array), st.integers(1, 4))
def test_bouc_wen_is_rate_independent(w1, m):
    p = XT_AXES["x"]
    dense, original = densify(w1, m)
    coarse = bouc_wen(w1, p.d, p.alpha, p.beta, p.gamma)
    np.testing.assert_allclose(bouc_wen(dense, p.d, p.alpha, p.beta, p.gamma)[original], coarse, atol=1e-9)


# ---------------------------------------------------------------------- Prandtl–Ishlinskii


@st.composite
def invertible_pi(draw):
    """Thresholds, weights and a linear term whose loading curve rises everywhere."""
    n = draw(st.integers(1, 12))
    r = np.sort(np.array(draw(st.lists(st.floats(0.01, 5.0), min_size=n, max_size=n, unique=True))))
    slopes = np.array(draw(st.lists(st.floats(0.05, 5.0), min_size=n + 1, max_size=n + 1)))
    return r, np.diff(slopes), float(slopes[0])  # weights may be negative; slopes stay > 0


def test_pi_operator_is_the_weighted_sum_of_plays():
    x = np.sin(np.linspace(0, 12, 200)) * np.linspace(1, 3, 200)
    r, w = np.array([0.0, 0.3, 1.0]), np.array([0.5, 1.0, -0.2])
    np.testing.assert_allclose(pi_operator(x, r, w, 0.7), 0.7 * x + play(x, r) @ w, rtol=0, atol=1e-15)


@checked
@given(invertible_pi(), paths)
def test_pi_inverse_round_trip(pi, v):
    r, w, p0 = pi
    scale = 1.0 + np.abs(v).max()
    assert np.max(np.abs(pi_operator(pi_inverse(v, r, w, p0), r, w, p0) - v)) < 1e-9 * scale
    assert np.max(np.abs(pi_inverse(pi_operator(v, r, w, p0), r, w, p0) - v)) < 1e-9 * scale


def test_pi_inverse_loading_curve_is_the_inverse_of_the_loading_curve():
    r, w, p0 = np.array([0.5, 1.0, 2.0]), np.array([1.0, -0.5, 2.0]), 1.0
    r_inv, w_inv, p_inv = pi_inverse_parameters(r, w, p0)
    # φ(x) = x + max(x−0.5, 0) − 0.5 max(x−1, 0) + 2 max(x−2, 0): slopes 1, 2, 1.5, 3.5
    np.testing.assert_allclose(r_inv, [0.5, 1.5, 3.0])
    np.testing.assert_allclose(np.cumsum(np.concatenate([[p_inv], w_inv])), [1, 1 / 2, 1 / 1.5, 1 / 3.5])


def test_pi_inverse_merges_a_zero_threshold_with_the_linear_term():
    r_inv, w_inv, p_inv = pi_inverse_parameters([0.0, 1.0], [2.0, 1.0])  # linear term as r = 0
    assert p_inv == 0.5 and r_inv.tolist() == [2.0] and w_inv.tolist() == [1 / 3 - 1 / 2]


def test_pi_inverse_refuses_a_non_monotone_loading_curve():
    with pytest.raises(ValueError, match="weights: the PI operator is not invertible"):
        pi_inverse_parameters([0.5, 1.0], [1.0, -2.0], linear=0.5)
    with pytest.raises(ValueError, match="weights: one weight per threshold"):
        pi_operator([0.0, 1.0], [0.5, 1.0], [1.0])
