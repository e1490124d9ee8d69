"""The generic controller suite: every type of the one registry (``CONTROLLER_TYPES``), the same properties.

Each controller is built from identified models — a Hammerstein model and a second-order
model that :func:`piezolab.identify.procedure.identify` fits on records of the simulated
stages here, and PLANT.md's sandwich with Bouc–Wen, generalised-PI, discretised-Preisach
and network blocks for the other hysteresis kernels — and run in closed loop on a simulated
stage, with pre-positioning (``hold``), the reference (``start_reference``) and a stretch
beyond the stroke, so that the command saturates. Properties:

- JSON: ``to_json`` → text → :func:`controller_from_json` gives the same JSON and the same
  commands bit for bit; an unknown field is a ValueError naming it;
- ``reset()`` then the same inputs gives the same commands bit for bit;
- where :func:`compiled_form` exists, the compiled form (from rest, or packed mid-run) gives
  the Python ``step``'s commands bit for bit; the types without one are listed;
- a non-finite y or r is a fault (:class:`FloatingPointError`, the runners' controller
  fault, in Python and compiled alike) that leaves the controller's state as it was;
- saturation: the integral does not wind up while the command is clamped (conditional
  integration); the IMC's back-calculation leaves it tracking its own model exactly after a
  saturated stretch.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import pytest

from piezolab.control import (CONTROLLER_TYPES, PID, CompoundController, FeedforwardPID, IMCController,
                              controller_from_json)
from piezolab.control.compiled import CompiledStepper, compiled_form
from piezolab.control.imc import ModelChain
from piezolab.control.tracking import begin_hold, begin_reference
from piezolab.control.tuning import ziegler_nichols
from piezolab.datasets import make_dataset
from piezolab.identify.continuous import identification_excitation
from piezolab.identify.procedure import identify
from piezolab.identify.step2 import identification_signals
from piezolab.models import LTIModel, SandwichModel
from piezolab.models.hysteresis_models import (BoucWenHysteresis, ExpandedInputNNHysteresis, GeneralizedPIHysteresis,
                                               PreisachHysteresis)
from piezolab.plants import make_plant
from piezolab.plants.xt_stage import XT_AXES
from piezolab.signals import design

FS = 30000.0
HOLD = 300  # pre-positioning samples (hold mode) before the reference starts
XT_REF = design("xt_reference", {"n_samples": 2400}, FS).samples
TARGET = float(XT_REF[0]) - 3.0  # PLANT.md's pre-positioning target, r(0) − 3 µm


def beyond_stroke(level: float) -> np.ndarray:
    """The XT reference with samples 900–1099 at ``level``, beyond the stroke: the command clamps at u_max."""
    out = XT_REF.copy()
    out[900:1100] = level
    return out


REF = beyond_stroke(70.0)
PASS = design("xt_reference", {"n_samples": 1200}, FS).samples  # the compound controller's pass


# ---------------------------------------------------------------------- models


def _records(plant: str, commands: dict[str, np.ndarray]) -> dict:
    out = {}
    for seed, (name, u) in enumerate(commands.items()):
        columns = make_plant(plant, seed=seed).run(np.column_stack([u] + [np.zeros_like(u)] * (plant == "xt-stage")))
        out[name] = make_dataset(columns.columns["x.applied"], columns.columns["x.measured"], FS, name=name)
    return out


@pytest.fixture(scope="module")
def models() -> dict:
    """Identified on the simulated stages (a Hammerstein model of xt-stage X, cc-actuator's linear part), and PLANT.md's."""
    xt = _records("xt-stage", {name: u for name, u in identification_signals(FS).items()})
    hammerstein = identify("hammerstein", degenerate=xt["degenerated"], sweep=xt["swept_sine"],
                           heldout=xt["heldout"], extra=[xt["pulse_sweep"]], options={"family": "bw"}).model
    cc = _records("cc-actuator", {"sweep": identification_excitation(30000, seed=0)})
    second_order = identify("second_order", sweep=cc["sweep"]).model
    a = XT_AXES["x"]

    def sandwich(h, h_inverse):
        return SandwichModel(LTIModel((0.0, a.b1), (1.0, -a.a1, -a.a2)), h,
                             LTIModel((0.0, a.e1, a.e2), (1.0, -a.c1, -a.c2)), h_inverse)

    def network(operator: str, seed: int) -> ExpandedInputNNHysteresis:
        rng = np.random.default_rng(seed)
        return ExpandedInputNNHysteresis(
            operator, (0.0, 0.4, 0.8), (0.7, 0.2, 0.1), 2, 2, tuple([2.0] * 6), tuple([1.5] * 6),
            tuple(tuple(rng.standard_normal(6) * 0.5) for _ in range(5)), tuple(rng.standard_normal(5) * 0.1),
            tuple(np.abs(rng.standard_normal(5)) + 0.5), (0.3, -0.1), 0.05)

    bw = BoucWenHysteresis(a.d, a.alpha, a.beta, a.gamma)
    gpi = GeneralizedPIHysteresis((0.3, 0.9, 1.8), (0.2, 0.1, 0.05), 3.5, (0.02, -0.003), 5.0)
    # 7 levels over L̂1's range at 0–10 V, ramps one cell wide, 28 weights ≥ 0: y(10 V) ≈ 43 µm (REF clamps)
    levels = np.linspace(0.0, 9.0, 8)[:-1]
    kp = PreisachHysteresis(tuple(levels), float(levels[1] - levels[0]),
                            tuple(float(w) for w in np.random.default_rng(3).uniform(0.0, 2.5, 28)), 0.5)
    return {"hammerstein": hammerstein, "second_order": second_order, "bw": sandwich(bw, bw.inverse()),
            "gpi": sandwich(gpi, gpi.inverse()), "preisach": sandwich(kp, kp.inverse()),
            "nn": sandwich(network("play", 1), network("backlash_inverse", 2)),
            "zn": ziegler_nichols(hammerstein, trim=0.5)}


# case -> (registry type, plant, builder[, the reference run on xt-stage])
CASES = {
    "pid": ("pid", "xt-stage", lambda m: m["zn"].pid()),
    "pid-limits": ("pid", "xt-stage", lambda m: m["zn"].pid(bias=1.0, u_min=0.5, u_max=8.0)),
    "imc-hammerstein": ("imc", "xt-stage", lambda m: IMCController(m["hammerstein"], reference=REF)),
    "imc-bw-one_dof": ("imc", "xt-stage",
                       lambda m: IMCController(m["bw"], a_f=0.3, n=2, form="one_dof", reference=REF)),
    "imc-gpi-rest-no_preview": ("imc", "xt-stage",
                                lambda m: IMCController(m["gpi"], filter_start="rest", preview=0, reference=REF)),
    # The paper's inverse network (not Ĥ solved); u_max below what it tops out at (≈ 1.36 V), so the
    # stretch beyond the stroke saturates
    "imc-nn-no_reference": ("imc", "xt-stage",
                            lambda m: IMCController(m["nn"], n=2, u_max=1.2, h_inverse="model")),
    "imc-bw-solved": ("imc", "xt-stage", lambda m: IMCController(m["bw"], h_inverse="solve", reference=REF)),
    "imc-preisach": ("imc", "xt-stage", lambda m: IMCController(m["preisach"], reference=REF)),
    "ff_pid-hammerstein": ("ff_pid", "xt-stage",
                           lambda m: FeedforwardPID(m["hammerstein"], kp=m["zn"].kp, ki=m["zn"].ki, kd=m["zn"].kd,
                                                    reference=REF)),
    "ff_pid-gpi-no_reference": ("ff_pid", "xt-stage",
                                lambda m: FeedforwardPID(m["gpi"], kp=0.05, ki=0.01, u_min=-1.0, u_max=9.5)),
    "ff_pid-preisach": ("ff_pid", "xt-stage",
                        lambda m: FeedforwardPID(m["preisach"], kp=0.05, ki=0.01, reference=REF)),
    "ff_pid-preisach-solved": ("ff_pid", "xt-stage",
                               lambda m: FeedforwardPID(m["preisach"], kp=0.05, ki=0.01, reference=REF,
                                                        h_inverse="solve")),
    "compound": ("compound", "cc-actuator",
                 lambda m: CompoundController(**m["second_order"].controller_settings(), reference=PASS)),
    "compound-no_reference": ("compound", "cc-actuator",
                              lambda m: CompoundController(**m["second_order"].controller_settings(), centers=(3, 5))),
}
# The types that have no compiled form: stepped from Python wherever they run.
NOT_COMPILED = {"compound"}


def test_every_registered_type_has_cases():
    assert {entry[0] for entry in CASES.values()} == set(CONTROLLER_TYPES)


@dataclass
class Case:
    name: str
    kind: str
    plant: str
    build: Callable
    models: dict
    ref: np.ndarray  # what the controller is asked to track after pre-positioning (one pass twice on cc-actuator)

    def make(self):
        return self.build(self.models)


def _case(name: str, models) -> Case:
    kind, plant, build, *ref = CASES[name]
    ref = ref[0] if ref else REF
    if plant == "cc-actuator":
        ref = np.concatenate([PASS, np.full(200, 70.0), PASS])  # beyond the actuator's stroke in between
    return Case(name, kind, plant, build, models, ref)


@pytest.fixture(params=list(CASES))
def case(request, models) -> Case:
    return _case(request.param, models)


@pytest.fixture(params=[name for name, entry in CASES.items() if entry[0] not in NOT_COMPILED])
def compiled_case(request, models) -> Case:
    """The cases of the types with a compiled form (the others are stepped from Python everywhere)."""
    return _case(request.param, models)


# ---------------------------------------------------------------------- runners


def closed_loop(controller, case: Case) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hold at TARGET for HOLD samples, then ``case.ref``, on the simulated stage: (y, r, u)."""
    stage = make_plant(case.plant, seed=0)
    row = np.zeros((1, len(stage.axes)))
    n = HOLD + len(case.ref)
    ys, rs, us = np.empty(n), np.empty(n), np.empty(n)
    begin_hold(controller)
    for k in range(n):
        if k == HOLD:
            begin_reference(controller)
        y, r = float(stage.measure()[0]), TARGET if k < HOLD else float(case.ref[k - HOLD])
        row[0, 0] = us[k] = controller.step(y, r)
        stage.run(row)
        ys[k], rs[k] = y, r
    return ys, rs, us


def replay(controller, ys, rs, start: int = 0) -> np.ndarray:
    """The commands for the inputs ``ys``, ``rs`` from sample ``start`` on (hold/reference as :func:`closed_loop`)."""
    out = np.empty(len(ys) - start)
    if start == 0:
        begin_hold(controller)
    for k in range(start, len(ys)):
        if k == HOLD:
            begin_reference(controller)
        out[k - start] = controller.step(ys[k], rs[k])
    return out


def same(a, b) -> bool:
    return np.asarray(a, dtype=np.float64).tobytes() == np.asarray(b, dtype=np.float64).tobytes()


# ---------------------------------------------------------------------- properties


def test_json_round_trip_gives_the_same_json_and_commands(case):
    controller = case.make()
    data = controller.to_json()
    assert data["type"] == case.kind
    again = controller_from_json(json.loads(json.dumps(data)))
    assert type(again) is type(controller) and again.to_json() == data
    first = baseline(case)
    assert same(replay(controller, *first[:2]), first[2])
    assert controller.to_json() == data  # running changes no setting
    assert same(closed_loop(again, case)[2], first[2])


def test_an_unknown_field_is_refused_by_name(case):
    data = case.make().to_json()
    with pytest.raises(ValueError, match="not_a_setting"):
        controller_from_json({**data, "not_a_setting": 1.0})


def test_reset_then_the_same_inputs_gives_the_same_commands(case):
    controller = case.make()
    ys, rs, us = baseline(case)
    replay(controller, ys, rs)
    controller.reset()
    assert same(replay(controller, ys, rs), us)
    controller.reset()  # and a reset mid-run, from a saturated state
    replay(controller, ys[:HOLD + 1000], rs[:HOLD + 1000])
    controller.reset()
    assert same(closed_loop(controller, case)[2], us)


@pytest.mark.parametrize("name", [name for name, entry in CASES.items() if entry[0] in NOT_COMPILED])
def test_the_types_without_a_compiled_form_say_so(name, models):
    python = _case(name, models).make()
    assert compiled_form(python) is None and CompiledStepper.of(python) is None


def test_the_compiled_form_gives_the_python_commands_bit_for_bit(compiled_case):
    case = compiled_case
    python = case.make()
    ys, rs, us = baseline(case)
    assert np.any((us == python.u_max) | (us == python.u_min)), "the reference should saturate the command"
    assert same(replay(CompiledStepper.of(case.make()), ys, rs), us)
    # packed mid-run (in a saturated stretch), the compiled form continues where the controller is
    half = HOLD + 1000
    python = case.make()
    replay(python, ys[:half], rs[:half])
    stepper = CompiledStepper.of(python)
    assert same(replay(stepper, ys, rs, start=half), us[half:])
    assert same(replay(python, ys, rs, start=half), us[half:])


_BASELINES: dict[str, tuple] = {}


def baseline(case: Case) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`closed_loop` of a fresh controller of ``case`` (deterministic: run once)."""
    if case.name not in _BASELINES:
        _BASELINES[case.name] = closed_loop(case.make(), case)
    return _BASELINES[case.name]


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
def test_a_non_finite_input_is_a_fault_that_leaves_the_state_alone(case, bad):
    kind = case.kind
    ys, rs, us = baseline(case)
    cut = HOLD + 500
    subjects = [case.make()]
    if kind not in NOT_COMPILED:
        subjects.append(CompiledStepper.of(case.make()))
    for controller in subjects:
        replay(controller, ys[:cut], rs[:cut])
        for y, r in ((bad, rs[cut]), (ys[cut], bad)):
            with pytest.raises(FloatingPointError, match=f"{kind}: the measurement or the reference is not finite"):
                controller.step(y, r)
        # the fault changed nothing: the controller goes on as if it had not been called
        assert same(replay(controller, ys, rs, start=cut), us[cut:])


def test_a_nan_command_by_overflow_is_a_pid_fault_that_leaves_the_integral_alone():
    # Finite y and r, gains whose terms overflow to +inf and −inf: u is NaN (docs/stage-protocol.md §14, "only by
    # overflow"). The PID faults and its integral keeps its value: the NaN step's sum (5) is not taken, as a NaN
    # input's is not (main's compiled PID stored it: nothing stopped a NaN u at the conditional integration).
    for subject in (PID(kp=1e308, ki=1e-3, kd=-1e308), CompiledStepper.of(PID(kp=1e308, ki=1e-3, kd=-1e308))):
        assert subject.step(0.0, 2.0) == 10.0  # first step (no derivative), kp·e = +inf: clamped at u_max, not integrated
        with pytest.raises(FloatingPointError, match="pid: the command is NaN"):
            subject.step(0.0, 5.0)  # kp·e = +inf, kd·(5 − 2) = −inf
    pid = PID(kp=1e308, ki=1e-3, kd=-1e308)
    pid.step(0.0, 2.0)
    with pytest.raises(FloatingPointError):
        pid.step(0.0, 5.0)
    assert pid._integral == 0.0


def _integral(controller) -> float:
    return float(controller._integral)


def test_saturation_does_not_wind_up(case):
    kind, controller, rs = case.kind, case.make(), case.ref
    if kind == "imc":
        # Against its own model as the plant (noise free), clamped and with limits it never reaches: the model
        # follows the applied command (d_m stays exactly 0) and after the saturated stretch the two loops agree
        # again — the inverse was back-calculated to the applied command, its hysteresis memory did not wind up.
        free = controller_from_json({**controller.to_json(), "u_min": -1e3, "u_max": 1e3})
        runs = []
        for subject in (controller, free):
            stage, y = ModelChain(subject.model), 0.0
            out, us, d_m = np.empty(len(rs)), np.empty(len(rs)), np.empty(len(rs))
            for k, r in enumerate(rs):
                out[k] = y
                us[k] = u = subject.step(y, float(r))
                d_m[k] = subject.last_d_m
                y = stage.step(u)
            runs.append((out, us, d_m))
        (out, us, d_m), (out_free, us_free, _) = runs
        clamped = (us == controller.u_max) | (us == controller.u_min)
        assert clamped[900:1100].sum() > 100 and controller.saturated == clamped.sum()
        assert np.all((us >= controller.u_min) & (us <= controller.u_max)) and free.saturated == 0
        assert np.all(d_m == 0.0)
        if controller.h_inverse != "model" or not isinstance(controller.model.h, ExpandedInputNNHysteresis):
            # Ĥ⁻¹ is Ĥ's exact inverse (analytic, or Ĥ solved)
            assert np.max(np.abs(out - out_free)[1200:]) < 1e-6
        return
    ys, integrals, us, weights = [], [], [], []
    stage = make_plant(case.plant, seed=0)
    row = np.zeros((1, len(stage.axes)))
    begin_reference(controller)
    for r in rs:
        y = float(stage.measure()[0])
        row[0, 0] = u = controller.step(y, float(r))
        stage.run(row)
        ys.append(y), us.append(u), integrals.append(_integral(controller))
        if kind == "compound":
            weights.append(controller.weights.copy())
    ys, us, integrals, errors = np.array(ys), np.array(us), np.array(integrals), rs - np.array(ys)
    assert np.all((us >= controller.u_min) & (us <= controller.u_max))
    pushing = ((us == controller.u_max) & (errors > 0)) | ((us == controller.u_min) & (errors < 0))
    held = np.flatnonzero(pushing[1:]) + 1
    assert len(held) > 100, "the reference should hold the command at a limit"
    assert np.all(integrals[held] == integrals[held - 1])  # frozen while the clamp holds against the error
    inside = np.flatnonzero((us[1:] > controller.u_min) & (us[1:] < controller.u_max) & (errors[1:] != 0)) + 1
    assert np.all(integrals[inside] != integrals[inside - 1])  # and integrating otherwise
    if kind == "compound" and controller.rbf:  # the network's weights are frozen while clamped, too
        weights = np.array(weights)
        clamped = np.flatnonzero((us[1:] == controller.u_max) | (us[1:] == controller.u_min)) + 1
        assert np.all(weights[clamped] == weights[clamped - 1])
