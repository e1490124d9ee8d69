"""The tracking runner (PLANT.md's pre-positioning) and the tracking metrics (XT 5.2)."""

from __future__ import annotations

import numpy as np
import pytest

from piezolab.control.imc import IMCController
from piezolab.control.pid import PID
from piezolab.control.tracking import PrePositioner, run_tracking
from piezolab.control.tuning import ziegler_nichols
from piezolab.metrics import per_pass_metrics, settle_time_ms, tracking_metrics, transition_time_ms
from piezolab.models import LTIModel, SandwichModel
from piezolab.models.hysteresis_models import BoucWenHysteresis
from piezolab.plants import make_plant
from piezolab.plants.xt_stage import XT_AXES
from piezolab.signals import XT_Y_SHIFT, design

FS = 30000.0
REF = design("xt_reference", {}, FS).samples
REF_Y = design("xt_reference", {"shift": XT_Y_SHIFT}, FS).samples


def true_model(axis: str = "x") -> SandwichModel:
    """PLANT.md's sandwich of one xt-stage axis, exactly (as in test_imc.py)."""
    a = XT_AXES[axis]
    h = BoucWenHysteresis(a.d, a.alpha, a.beta, a.gamma)
    return SandwichModel(LTIModel((0.0, a.b1), (1.0, -a.a1, -a.a2)), h,
                         LTIModel((0.0, a.e1, a.e2), (1.0, -a.c1, -a.c2)), h.inverse())


# ---------------------------------------------------------------------- PrePositioner


def test_prepositioner_needs_every_axis_in_band_for_the_hold_time():
    pre = PrePositioner([1.0, 2.0], band_um=0.01, hold_samples=3, max_samples=100)
    feed = [(0.0, 2.0), (1.0, 2.0), (1.005, 2.0), (1.0, 2.02), (1.0, 2.0), (1.0, 1.991), (0.999, 2.0)]
    done = [pre.update(y) for y in feed]
    assert done == [False, False, False, False, False, False, True]  # the 2.02 sample restarts the count
    assert pre.state == "settled" and pre.samples == 6 and pre.done
    assert pre.update((5.0, 5.0))  # stays done


def test_prepositioner_times_out():
    pre = PrePositioner([1.0], hold_samples=2, max_samples=4)
    assert [pre.update([0.0]) for _ in range(6)] == [False] * 4 + [True, True]
    assert pre.state == "timeout" and pre.samples == 4
    with pytest.raises(ValueError, match="band_um"):
        PrePositioner([1.0], band_um=0.0)
    with pytest.raises(ValueError, match="hold_samples"):
        PrePositioner([1.0], hold_samples=0)


# ---------------------------------------------------------------------- run_tracking


def test_pre_positioning_settles_then_the_reference_is_scored_from_its_start():
    ctrl = IMCController(true_model(), reference=REF)
    record = run_tracking(make_plant("xt-stage", seed=0), {"x": ctrl}, {"x": REF})
    start = record.start
    assert record.preposition_state == "settled" and start == record.preposition_samples
    assert 30 <= start < 200  # IMC: two samples to arrive, 30 to hold
    assert record.n_samples == start + len(REF)
    target = REF[0] - 3.0
    assert np.all(record.columns["x.reference"][:start] == target)
    held = record.columns["x.measured"][start - 29 : start + 1]  # 1 ms in band, the first scored sample included
    assert np.all(np.abs(held - target) <= 0.01) and abs(record.columns["x.measured"][start - 30] - target) > 0.01
    assert np.array_equal(record.scored("x", "reference"), REF)
    assert abs(record.scored("x", "measured")[0] - target) <= 0.01
    assert np.all(record.columns["y.command"] == 0.0) and np.all(record.columns["y.applied"] == 0.0)
    metrics = tracking_metrics(record.scored("x", "reference"), record.scored("x", "measured"), FS)
    assert metrics["max_err_um"] < 0.02 and metrics["settle_ms"] <= 3.0
    assert record.spec["preview_samples"] == {"x": 2}


def test_both_axes_and_a_controller_without_preview():
    controllers = {"x": IMCController(true_model("x"), reference=REF),
                   "y": IMCController(true_model("y"), reference=REF_Y)}
    record = run_tracking(make_plant("xt-stage", seed=0), controllers, {"x": REF, "y": REF_Y})
    assert record.preposition_state == "settled"
    for axis, ref in (("x", REF), ("y", REF_Y)):
        m = tracking_metrics(ref, record.scored(axis, "measured"), FS)
        assert m["max_err_um"] < 0.02 and m["settle_ms"] <= 3.0, axis
    zn = ziegler_nichols(true_model())
    record = run_tracking(make_plant("xt-stage", seed=0), {"x": zn.pid()}, {"x": REF}, max_preposition_s=0.1)
    assert record.preposition_state == "settled"
    pid = tracking_metrics(REF, record.scored("x", "measured"), FS)
    assert pid["max_err_um"] > 0.2  # PID lags the 150 Hz start


def test_without_offset_nothing_is_pre_positioned_and_timeouts_are_reported():
    record = run_tracking(make_plant("xt-stage", seed=0), {"x": PID(0.3, 0.1)}, {"x": REF[:100]},
                          initial_offset_um=None)
    assert record.start == 0 and record.preposition_state == "none" and record.n_samples == 100
    record = run_tracking(make_plant("xt-stage", seed=0), {"x": PID(0.01)}, {"x": REF[:100]},
                          max_preposition_s=0.002)  # a weak P controller cannot settle in 2 ms
    assert record.preposition_state == "timeout" and record.start == 60
    with pytest.raises(ValueError, match="unknown axes"):
        run_tracking(make_plant("xt-stage"), {"z": PID(1.0)}, {"z": REF})
    with pytest.raises(ValueError, match="no reference"):
        run_tracking(make_plant("xt-stage"), {"x": PID(1.0)}, {"y": REF})


# ---------------------------------------------------------------------- metrics


def test_settle_time_of_a_known_exponential():
    tau = 1e-3
    t = np.arange(3000) / FS
    error = 3.0 * np.exp(-t / tau)
    r = np.full_like(t, 10.0)
    m = tracking_metrics(r, r - error, FS)
    expected = tau * np.log(3.0 / 0.1) * 1e3  # 3.401 ms
    assert m["settle_ms"] == pytest.approx(expected, abs=1e3 / FS)
    assert m["max_err_um"] == pytest.approx(3.0 * np.exp(-0.01 / tau), rel=1e-9)
    assert transition_time_ms(r, r - error, FS) == pytest.approx(tau * np.log(20.0) * 1e3, abs=1e3 / FS)  # 5 %
    assert settle_time_ms(np.zeros(10), FS, 0.1) == 0.0


def test_a_band_never_entered_gives_none():
    r = np.zeros(1000)
    assert tracking_metrics(r, r + 0.5, FS)["settle_ms"] is None
    y = np.where(np.arange(1000) < 999, 0.0, 1.0)  # leaves the band on the last sample
    assert tracking_metrics(r, y, FS)["settle_ms"] is None
    assert transition_time_ms(r, r, FS) is None  # no initial error, no band


def test_max_and_rms_after_the_first_10_ms():
    r = np.zeros(1000)
    y = np.zeros(1000)
    y[:300] = 5.0  # inside the skipped 10 ms
    y[300:] = np.where(np.arange(700) % 2, 0.02, -0.02)
    m = tracking_metrics(r, y, FS)
    assert m["max_err_um"] == pytest.approx(0.02) and m["rms_err_um"] == pytest.approx(0.02)
    assert m["settle_ms"] == pytest.approx(10.0)
    with pytest.raises(ValueError, match="shape"):
        tracking_metrics(r, y[:-1], FS)


def test_per_pass_metrics_score_each_pass_on_its_own():
    n = 1500
    r = np.sin(np.arange(n) / 100.0)
    y = np.concatenate([r + 0.3, r + 0.05, r + 0.01])
    passes = per_pass_metrics(r, y, FS)
    assert [p["max_err_um"] for p in passes] == pytest.approx([0.3, 0.05, 0.01])
    assert [p["settle_ms"] for p in passes] == [None, 0.0, 0.0]
    with pytest.raises(ValueError, match="whole passes"):
        per_pass_metrics(r, y[:-1], FS)
