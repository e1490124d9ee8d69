"""XT §4's IMC (eq. 26–36), the per-sample model blocks, ZN tuning and the feedforward PID.

The plant model here is the exact sandwich of PLANT.md's X axis, built from
piezolab.models (Bouc–Wen Ĥ with its exact inverse): no identification in this file.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.signal import lfilter

from piezolab.control import _stepping as S
from piezolab.control._stepping import LTIBlock, block_for
from piezolab.control.base import Controller, controller_from_json
from piezolab.control.feedforward import FeedforwardPID
from piezolab.control.imc import IMCController, InverseChain, ModelChain, approximate_inverse, without_one_delay
from piezolab.control.imc_filter import imc_filter
from piezolab.control.tuning import RULES, closed_loop_poles, linearise, ziegler_nichols
from piezolab.models import LTIModel, SandwichModel, model_from_json
from piezolab.models.hysteresis_models import (BoucWenHysteresis, ExpandedInputNNHysteresis,
                                               GeneralizedPIHysteresis)
from piezolab.plants import make_plant
from piezolab.plants.xt_stage import XT_AXES
from piezolab.signals import design

FS = 30000.0
REF = design("xt_reference", {}, FS).samples


def true_model(axis: str = "x") -> SandwichModel:
    """PLANT.md's sandwich of one xt-stage axis, exactly."""
    a = XT_AXES[axis]
    h = BoucWenHysteresis(a.d, a.alpha, a.beta, a.gamma)
    return SandwichModel(LTIModel((0.0, a.b1), (1.0, -a.a1, -a.a2)), h,
                         LTIModel((0.0, a.e1, a.e2), (1.0, -a.c1, -a.c2)), h.inverse())


def closed_loop(controller, reference, *, seed: int = 0):
    """y = measure; u = step(y, r); run — on xt-stage X; returns (u, measured, position)."""
    plant = make_plant("xt-stage", seed=seed)
    n = len(reference)
    u, meas, pos = np.empty(n), np.empty(n), np.empty(n)
    row = np.zeros((1, 2))
    for k in range(n):
        y = plant.measure()[0]
        row[0, 0] = u[k] = controller.step(float(y), float(reference[k]))
        pos[k] = plant.run(row).columns["x.position"][0]
        meas[k] = y
    return u, meas, pos


def model_loop(controller, plant_model: SandwichModel, reference):
    """The controller against a noise-free model as the plant (no DAC): returns y."""
    plant = ModelChain(plant_model)
    y, out = 0.0, np.empty(len(reference))
    for k, r in enumerate(reference):
        out[k] = y
        y = plant.step(controller.step(y, float(r)))
    return out


# ---------------------------------------------------------------------- per-sample blocks


def _random_path(n=3000, seed=0, scale=0.3, offset=2.0):
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.standard_normal(n)) * scale / np.sqrt(n / 100) + offset * np.sin(np.arange(n) / 300.0) + offset


def _stepped(model, path):
    block = block_for(model)
    return np.array([block.step(v) for v in path])


def test_lti_block_is_lfilter_bit_for_bit_and_starts_in_steady_state():
    x = _random_path()
    for b, a in (((0.0, 0.245), (1.0, -0.6, -0.084)), ((1.0, -0.69, 0.22), (1.0, -0.17)), ((0.78,), (1.0,))):
        block = LTIBlock(b, a)
        assert np.array_equal(np.array([block.step(v) for v in x]), lfilter(b, a, x))
    block = LTIBlock(*imc_filter(0.355, 3))
    block.set_steady(7.0)
    assert [block.step(7.0) for _ in range(5)] == pytest.approx([7.0] * 5, abs=1e-12)


def test_bouc_wen_blocks_are_the_models_bit_for_bit():
    h = true_model().h
    w1 = _random_path()
    fwd, inv = block_for(h), block_for(h.inverse())
    w2 = np.array([fwd.step(v) for v in w1])
    assert np.array_equal(w2, h.simulate(w1))
    back = np.array([inv.step(v) for v in w2])
    assert np.array_equal(back, h.inverse().simulate(w2))
    assert np.max(np.abs(back - w1)) < 1e-12


def test_generalised_pi_and_network_blocks_follow_simulate():
    w1 = _random_path()
    gpi = GeneralizedPIHysteresis((0.3, 0.9, 1.8), (0.2, 0.1, 0.05), 1.0, (0.02, -0.003), 5.0)
    w2 = gpi.simulate(w1)
    assert np.max(np.abs(_stepped(gpi, w1) - w2)) < 1e-12
    inv = gpi.inverse()
    assert np.max(np.abs(_stepped(inv, w2) - inv.simulate(w2))) < 1e-12
    assert np.max(np.abs(_stepped(inv, w2) - w1)) < 1e-9
    rng = np.random.default_rng(1)
    for operator in ("play", "backlash_inverse"):
        m, nh = 2, 5
        net = ExpandedInputNNHysteresis(
            operator, (0.0, 0.4, 0.8), (0.7, 0.2, 0.1), m, 2, tuple([2.0] * 6), tuple([1.5] * 6),
            tuple(tuple(rng.standard_normal(6) * 0.5) for _ in range(nh)), tuple(rng.standard_normal(nh) * 0.1),
            tuple(rng.standard_normal(nh)), (0.3, -0.1), 0.05)
        assert np.max(np.abs(_stepped(net, w1) - net.simulate(w1))) < 1e-12, operator


def test_approximate_inverse_removes_the_delay_and_keeps_the_static_gain():
    l2 = true_model().l2
    inv = approximate_inverse(l2)  # eq. 27: L2's zero 0.17 is inside, only the delay goes
    assert inv.delay == 1 and inv.dropped_zeros == () and inv.kept_gain == 1.0
    assert inv.b == pytest.approx((1.0, -0.69, 0.22)) and inv.a == pytest.approx((1.0, -0.17))
    x = _random_path()
    y = l2.simulate(x)
    assert np.max(np.abs(lfilter(inv.b, inv.a, y)[1:] - x[:-1])) < 1e-9  # (A/B′)y (k) = w2(k − 1)
    nmp = LTIModel((0.0, 1.0, -1.5), (1.0, -0.5))  # zero at 1.5: non-minimum phase (eq. 28)
    inv = approximate_inverse(nmp)
    assert inv.dropped_zeros == pytest.approx((1.5,)) and inv.kept_gain == pytest.approx(-0.5)
    assert nmp.dc_gain * (sum(inv.b) / sum(inv.a)) == pytest.approx(1.0)
    assert np.all(np.abs(np.roots(inv.a)) < 1.0)
    l1, l2 = without_one_delay(true_model().l1, true_model().l2)
    assert l1.delay == 0 and l2.delay == 1


# ---------------------------------------------------------------------- IMC


@pytest.mark.parametrize("n", [1, 2, 3])
def test_filter_has_unit_gain_on_a_step(n):
    block = LTIBlock(*imc_filter(0.355, n))
    response = np.array([block.step(1.0) for _ in range(200)])
    assert response[-1] == pytest.approx(1.0, abs=1e-12)
    assert np.all(np.diff(response) >= -1e-15) and response.max() <= 1.0 + 1e-12  # no overshoot


def test_steady_state_is_exact_despite_model_error():
    """Eq. 34: with F(1) = 1 a constant r is reached exactly even when Ĝp ≠ Ps (here 10 % gain error)."""
    model = true_model()
    wrong = model.with_parts(l1=LTIModel((0.0, 0.9 * 0.245), model.l1.a))
    for form in ("two_dof", "one_dof"):
        y = model_loop(IMCController(wrong, form=form), model, np.full(600, 12.0))
        assert y[-1] == pytest.approx(12.0, abs=1e-9), form


def test_true_model_tracks_the_xt_reference_on_the_stage():
    u, meas, pos = closed_loop(IMCController(true_model(), reference=REF), REF)
    err = np.abs(REF - pos)[300:]
    assert err.max() < 0.01  # measured: 5.8 nm on the noise-free position (sensor noise fed back, DAC)
    assert np.sqrt(np.mean(err ** 2)) < 0.003  # 1.7 nm
    assert np.abs(REF - meas)[300:].max() < 0.02  # 11.5 nm on the measurement


def test_without_preview_the_delay_costs_0_64_um_and_one_dof_lags_by_the_filter():
    """PAPER-NOTES notes 11 and 12, on the true model."""
    _, _, pos = closed_loop(IMCController(true_model(), reference=REF, preview=0), REF)
    assert 0.6 < np.abs(REF - pos)[300:].max() < 0.7  # 0.639 µm
    _, _, pos = closed_loop(IMCController(true_model(), reference=REF, form="one_dof"), REF)
    slope = np.max(np.abs(np.diff(REF[300:])))  # µm per sample after 10 ms
    lag = slope * 0.355 / (1 - 0.355)
    assert 0.85 * lag < np.abs(REF - pos)[300:].max() < 1.05 * lag  # 0.178 µm vs 0.186


def test_one_and_two_dof_agree_for_a_constant_reference():
    r = np.full(1500, 14.0)  # from rest: the first samples saturate
    outs = [closed_loop(IMCController(true_model(), form=form), r) for form in ("one_dof", "two_dof")]
    assert np.max(np.abs(outs[0][0] - outs[1][0])) < 1e-9
    assert np.max(np.abs(outs[0][2] - outs[1][2])) < 1e-9
    assert np.abs(outs[1][2][-500:] - 14.0).max() < 0.01
    assert np.sum(outs[0][0] == 10.0) >= 1  # saturated, back-calculated alike in both forms


def test_a_perfect_model_gives_zero_model_error_and_exact_tracking_with_preview():
    """Against its own model (no noise, no DAC) d_m is 0 and y(k) = r(k) once the first P samples pass."""
    for model in (true_model(), true_model().with_parts(l1=LTIModel((0.8,)))):  # sandwich and Hammerstein (L̂1 static)
        ctrl = IMCController(model, reference=REF)
        y = model_loop(ctrl, model, REF)
        assert ctrl.delay == model.l1.delay + model.l2.delay and ctrl.preview_samples == ctrl.delay
        assert ctrl.last_d_m == 0.0
        # From rest the first samples saturate; the governor hands the deficit back at F's pole (0.355):
        # its decay, (1 + 0.645 k)·0.355^k, is below 1e-9 of the µm-sized deficit within 40 samples.
        assert np.max(np.abs(y - REF)[60:]) < 1e-9


def test_saturation_does_not_wind_up_the_inverse():
    """From rest to 40 µm saturates the first samples; afterwards the loop is exact again."""
    model = true_model()
    ctrl = IMCController(model)
    y = model_loop(ctrl, model, np.full(300, 40.0))
    assert ctrl.saturated >= 1
    assert np.abs(y[-100:] - 40.0).max() < 1e-9


def _lightly_damped(model: SandwichModel, hz: float = 2000.0, zeta: float = 0.02) -> SandwichModel:
    """``model`` with L̂2 a flexure at ``hz``, damping ``zeta`` (poles exp(−ζω ± jω√(1−ζ²))·Ts), L̂2's static gain kept."""
    w = 2 * np.pi * hz / FS
    radius, angle = np.exp(-zeta * w), w * np.sqrt(1 - zeta ** 2)
    c1, c2 = 2 * radius * np.cos(angle), -radius ** 2
    e = model.l2.dc_gain * (1 - c1 - c2) / 2
    return model.with_parts(l2=LTIModel((0.0, e, e), (1.0, -c1, -c2)))


def test_a_saturating_step_on_a_lightly_damped_flexure_settles_through_the_governor():
    """The deficit a saturation leaves is handed back at F's pole: the loop settles on its own model.

    With a_F = 0 (back-calculation alone, greedy) the deadbeat inverse asks again at once for the
    ringing's cancellation, saturates again and locks into a rail-to-rail limit cycle.
    """
    model = _lightly_damped(true_model())
    r = np.concatenate([np.full(600, 12.0), np.full(1400, 24.0)])  # from rest to 12 µm, then a 12 µm step
    for a_f in (0.355, 0.6):
        ctrl = IMCController(model, a_f=a_f, reference=r)
        y = model_loop(ctrl, model, r)
        assert 1 <= ctrl.saturated < 40
        assert np.abs(y - r)[100:590].max() < 1e-6 and np.abs(y - r)[700:].max() < 1e-6
    greedy = IMCController(model, a_f=0.0, reference=r)
    y = model_loop(greedy, model, r)
    assert greedy.saturated > 1000 and np.abs(y - r)[-400:].max() > 10.0


def test_without_saturation_the_governor_leaves_the_loop_alone():
    model = true_model()
    ctrl = IMCController(model, reference=REF, u_min=-1e3, u_max=1e3)
    plant, y = ModelChain(model), 0.0
    for r in REF:
        y = plant.step(ctrl.step(y, float(r)))
        assert ctrl._st[4] == 0.0  # the deficit D(k)
    assert ctrl.saturated == 0


def _network(operator: str = "play", seed: int = 1) -> ExpandedInputNNHysteresis:
    rng = np.random.default_rng(seed)
    return ExpandedInputNNHysteresis(
        operator, (0.0, 0.4, 0.8), (0.7, 0.2, 0.1), 2, 2, tuple([2.0] * 6), tuple([1.5] * 6),
        tuple(tuple(rng.standard_normal(6) * 0.5) for _ in range(5)), tuple(rng.standard_normal(5) * 0.1),
        tuple(rng.standard_normal(5)), (0.3, -0.1), 0.05)


def test_solving_h_is_its_exact_inverse_where_an_analytic_one_exists():
    """h_inverse="solve": Ĥ⁻¹ found per sample from Ĥ's own state gives what the analytic inverse gives."""
    model = true_model()
    solved, exact = InverseChain(model, "solve"), InverseChain(model, "model")
    targets = REF[:6000]
    got, want = np.array([solved.step(t) for t in targets]), np.array([exact.step(t) for t in targets])
    assert np.max(np.abs(got - want)) < 1e-9
    ctrl = IMCController(model, reference=REF, h_inverse="solve")
    assert np.max(np.abs(model_loop(ctrl, model, REF) - REF)[60:]) < 1e-9  # its own model followed exactly


def test_auto_solves_only_a_network_and_a_bad_choice_is_refused_by_name():
    kind = lambda c: int(c._kernel.int_slot(S.I_CFG)[S.ICFG_H_INV_KIND])  # noqa: E731
    network = true_model().with_parts(h=_network(), h_inverse=_network("backlash_inverse", 2))
    assert kind(IMCController(network)) == S.SOLVED + S.NN
    assert kind(IMCController(network, h_inverse="model")) == S.NN  # the paper's inverse network
    assert kind(IMCController(true_model())) == S.BW_INVERSE  # the exact inverse
    assert kind(FeedforwardPID(network, kp=0.1)) == S.SOLVED + S.NN
    for make in (lambda: IMCController(network, h_inverse="newton"), lambda: FeedforwardPID(network, kp=0.1, h_inverse=1)):
        with pytest.raises(ValueError, match=r"\.h_inverse: must be one of \['auto', 'model', 'solve'\]"):
            make()
    ctrl = IMCController(network, h_inverse="solve")
    assert controller_from_json(json.loads(json.dumps(ctrl.to_json()))).to_json() == ctrl.to_json()


def test_a_solved_inverse_answers_within_its_bounds_what_comes_closest():
    """A target no input reaches in one sample (from rest, a network moves only part way) gets the
    bound's input, the closest — never an unbounded one."""
    for h in (_network(), BoucWenHysteresis(*[getattr(XT_AXES["x"], n) for n in ("d", "alpha", "beta", "gamma")])):
        block = S.solved_inverse(h, (-1.0, 4.0))
        for target in (1e6, -1e6):
            x = block.step(target)
            assert -1.0 <= x <= 4.0
            probe = [abs(S.block_for(h).step(v) - target) for v in np.linspace(-1.0, 4.0, 51)]
            assert abs(S.block_for(h).step(x) - target) <= min(probe) + 1e-12
            block.reset()
    with pytest.raises(ValueError, match="bounds"):
        S.solved_inverse(_network(), (1.0, 1.0))


def test_hold_mode_previews_nothing_and_start_reference_restarts_the_reference():
    ctrl = IMCController(true_model(), reference=REF)
    ctrl.hold()
    held = model_loop(ctrl, true_model(), np.full(200, 11.0))
    assert held[-1] == pytest.approx(11.0, abs=1e-9)
    ctrl.start_reference()
    assert ctrl._k == 0 and ctrl._tracking
    with pytest.raises(ValueError, match="no reference"):
        IMCController(true_model()).start_reference()


def test_json_round_trip_is_bit_exact_and_checked():
    for ctrl in (IMCController(true_model(), reference=REF[:800], form="one_dof", a_f=0.3, n=2),
                 IMCController(true_model(), reference=REF[:800], preview=0),
                 FeedforwardPID(true_model(), kp=0.3, ki=0.1, kd=0.2, reference=REF[:800])):
        data = json.loads(json.dumps(ctrl.to_json()))
        again = controller_from_json(data)
        assert isinstance(again, Controller) and type(again) is type(ctrl)
        assert again.to_json() == ctrl.to_json()
        assert np.array_equal(closed_loop(ctrl, REF[:800])[0], closed_loop(again, REF[:800])[0])
        assert data["preview_samples"] == ctrl.preview_samples and "model" in data
        assert model_from_json(data["model"]).to_json() == true_model().to_json()
        with pytest.raises(ValueError, match="unknown fields"):
            controller_from_json({**data, "gain": 1.0})
        with pytest.raises(ValueError, match="preview_samples"):
            controller_from_json({**data, "preview_samples": 7})


def test_invalid_settings_are_refused():
    with pytest.raises(ValueError, match="form"):
        IMCController(true_model(), form="three_dof")
    with pytest.raises(ValueError, match="a_F"):
        IMCController(true_model(), a_f=1.0)
    with pytest.raises(ValueError, match="preview"):
        IMCController(true_model(), preview=-1)
    with pytest.raises(TypeError, match="SandwichModel"):
        IMCController(true_model().l1)
    with pytest.raises(ValueError, match="delay"):
        IMCController(true_model().with_parts(l1=LTIModel((1.0,)), l2=LTIModel((1.0, -0.17), (1.0, -0.69, 0.22))))


# ---------------------------------------------------------------------- ZN tuning and feedforward PID


def test_ziegler_nichols_gives_finite_positive_gains_and_a_stable_loop():
    model = true_model()
    lti = linearise(model)
    assert lti.dc_gain == pytest.approx(5.0, rel=0.05)  # ~50 µm over 10 V
    for rule in RULES:
        zn = ziegler_nichols(model, rule=rule)
        assert all(np.isfinite(g) and g > 0 for g in (zn.kp, zn.ki, zn.kd)), rule
        assert 0.5 < zn.ultimate_gain < 0.8 and 5.0 < zn.ultimate_period_samples < 8.0  # 0.654 V/µm, 6.30 samples
        poles = closed_loop_poles(lti, zn.kp, zn.ki, zn.kd)
        if rule != "pessen":  # Pessen's integral rule is the aggressive one: |pole| 1.03 here
            assert np.abs(poles).max() < 1.0, rule
    zn = ziegler_nichols(model)
    assert (zn.kp, zn.ki, zn.kd) == pytest.approx((0.6 * zn.ultimate_gain, 0.6 * zn.ultimate_gain / (0.5 * zn.ultimate_period_samples),
                                                   0.6 * zn.ultimate_gain * 0.125 * zn.ultimate_period_samples))
    assert ziegler_nichols(model, trim=0.5).kp == pytest.approx(0.5 * zn.kp)
    # the gains on the nonlinear model itself: a step settles without oscillation growing
    y = model_loop(zn.pid(), model, np.full(3000, 20.0))
    assert np.abs(y[-500:] - 20.0).max() < 1e-3 and y.max() < 30.0


def test_feedforward_pid_tracks_with_the_inverse_and_pid_corrects_model_error():
    model = true_model()
    zn = ziegler_nichols(model)
    _, _, pos = closed_loop(FeedforwardPID(model, kp=zn.kp, ki=zn.ki, kd=zn.kd, reference=REF), REF)
    assert np.abs(REF - pos)[300:].max() < 0.02
    wrong = model.with_parts(l1=LTIModel((0.0, 0.9 * 0.245), model.l1.a))
    _, _, pos_ff = closed_loop(FeedforwardPID(wrong, kp=0.0, reference=REF), REF)
    _, _, pos_pid = closed_loop(FeedforwardPID(wrong, kp=zn.kp, ki=zn.ki, kd=zn.kd, reference=REF), REF)
    assert np.abs(REF - pos_pid)[300:].max() < 0.5 * np.abs(REF - pos_ff)[300:].max()
