"""The papers' batch specs (experiments/*.toml): they parse, every run validates against the
backend's run spec models, every signal designs within its stage's ranges, every controller
builds, and the numbers in them are the papers' (PAPER-NOTES.md).

Model references ("run:<ref>/<axis>/<method>") are replaced by PLANT.md's exact sandwich of
that axis (piezolab.models, no identification) to build the controllers.
"""

from __future__ import annotations

import copy
import math

import pytest
from pydantic import TypeAdapter

from backend.runs.plan import identification_records, tracking_references
from backend.runs.schemas import BatchCreate, IdentificationRunCreate, RunCreate, TrackingRunCreate
from experiments import PAPER_BATCHES, spec_path
from experiments.specs import SpecError, load_batch, parse_batch
from piezolab.control import controller_from_json, ziegler_nichols
from piezolab.models import LTIModel, SandwichModel
from piezolab.models.hysteresis_models import BoucWenHysteresis
from piezolab.plants.xt_stage import XT_AXES
from piezolab.models.second_order import SecondOrderModel
from services.bus.messages import AxisInfo, StageInfo
from services.control.runner import resolve_controller
from services.stage.driver import SimulatedStageDriver

STAGES = {"xt1": "xt-stage", "cc1": "cc-actuator"}  # the stage ids the specs use -> their plants
MAX_SAMPLES = 10_000_000
RUN_SPEC = TypeAdapter(RunCreate)


def stage_info(stage_id: str) -> StageInfo:
    """What the stage service answers for a simulated stage of that plant (services/stage/service.py)."""
    info = SimulatedStageDriver(STAGES[stage_id]).info
    return StageInfo(id=stage_id, plant=info.name, simulated=True, sample_rate=info.sample_rate,
                     axes=[AxisInfo(name=a, input_range=info.input_range, output_range=info.output_range,
                                    sensor_range=info.sensor_range) for a in info.axes],
                     internal_signals=list(info.internal_signals), max_samples=MAX_SAMPLES, watchdog_ms=50.0,
                     capabilities=["playback", "remote_loop", "colocated_loop"])


CC_LINEAR_PART = (2.0e5, 12.6, 0.02)  # PLANT.md's cc-actuator: k/T, c/T, m/T


def exact_model(axis: str) -> SandwichModel:
    a = XT_AXES[axis]
    h = BoucWenHysteresis(a.d, a.alpha, a.beta, a.gamma)
    return SandwichModel(LTIModel((0.0, a.b1), (1.0, -a.a1, -a.a2)), h,
                         LTIModel((0.0, a.e1, a.e2), (1.0, -a.c1, -a.c2)), h.inverse())


@pytest.fixture(scope="module")
def specs():
    return {name: load_batch(spec_path(name)) for name in PAPER_BATCHES}


@pytest.fixture(scope="module")
def infos():
    return {stage: stage_info(stage) for stage in STAGES}


def _runs(specs):
    return [(name, run) for name, spec in specs.items() for run in spec["runs"]]


def test_each_paper_batch_parses_with_its_runs(specs):
    refs = {name: [run.get("ref") for run in spec["runs"]] for name, spec in specs.items()}
    assert refs == {"xt2013-identification": ["ident"],
                    "xt2013-tracking": ["ident", "pid", "ff_pid", "hammerstein_imc", "sandwich_imc", "sandwich_imc_xy"],
                    "cc2020-compound": ["ident", "compound", "compound_no_rbf"]}
    for name, spec in specs.items():
        assert spec["name"] == name and spec["description"]


def test_every_run_validates_against_the_backends_run_spec(specs):
    for name, spec in specs.items():
        BatchCreate.model_validate(spec)
        for run in spec["runs"]:
            parsed = RUN_SPEC.validate_python(run)
            assert parsed.kind == run["kind"], (name, run.get("ref"))


def test_every_signal_and_reference_designs_within_its_stage(specs, infos):
    for name, run in _runs(specs):
        parsed = RUN_SPEC.validate_python(run)
        info = infos[parsed.stage]
        if isinstance(parsed, IdentificationRunCreate):
            records = identification_records(parsed, info, MAX_SAMPLES)
            for axis, roles in records.items():
                assert list(roles)[:2] == ["degenerate", "sweep"] and "validation" in roles, (name, axis)
        else:
            references = tracking_references(parsed, info, MAX_SAMPLES)
            assert set(references) == set(parsed.axes)


def _resolved(controller: dict, references: dict, axis: str) -> dict:
    """The controller JSON as the stage gets it, made by the control service's own resolution
    (services/control/runner.py), with the batch's model references as the plants' exact models."""
    spec = copy.deepcopy(controller)
    for key in ("model", "tuning_model"):
        if isinstance(spec.get(key), str) and spec[key].startswith("run:"):
            method = spec[key].split("/")[2]
            # second_order: the friction length an identification with a slow record finds (≈ 2.8 µm)
            spec[key] = (SecondOrderModel(*CC_LINEAR_PART, friction_length_um=2.8).to_json() if method == "second_order"
                         else exact_model(spec[key].split("/")[1]).to_json())
    return resolve_controller(spec, references["all"][axis], None, reference_pass=references["pass"][axis])


def test_every_controller_builds_from_its_json(specs, infos):
    built = {}
    for name, run in _runs(specs):
        parsed = RUN_SPEC.validate_python(run)
        if not isinstance(parsed, TrackingRunCreate):
            continue
        references = {"all": tracking_references(parsed, infos[parsed.stage], MAX_SAMPLES),
                      "pass": tracking_references(parsed.model_copy(update={"axes": {
                          axis: a.model_copy(update={"repeat": 1}) for axis, a in parsed.axes.items()}}),
                          infos[parsed.stage], MAX_SAMPLES)}
        for axis, axis_spec in parsed.axes.items():
            controller = controller_from_json(_resolved(axis_spec.controller, references, axis))
            built[(run["ref"], axis)] = controller
    assert {type(c).__name__ for c in built.values()} == {"PID", "FeedforwardPID", "IMCController",
                                                           "CompoundController"}
    assert built[("sandwich_imc", "x")].preview_samples == 2  # the sandwich's delay (PAPER-NOTES note 11)
    assert built[("compound_no_rbf", "x")].rbf is False and built[("compound", "x")].rbf is True


def test_the_specs_carry_the_papers_numbers(specs):
    ident = specs["xt2013-identification"]["runs"][0]
    signals = ident["axes"]["x"]["signals"]
    assert signals["degenerate"]["params"] == {"m_A": 0.01, "m_f": 0.003, "register_length": 8, "n_samples": 700}
    assert signals["sweep"]["params"] == {"A_m": 3.0, "f_m": 800.0, "alpha": 0.0003, "beta": 0.0006, "phi": 0.0,
                                             "offset": 1.1, "n_samples": 4000}
    validation = signals["validation"]["params"]
    assert (validation["A"], validation["f"], validation["offset"], validation["n_samples"]) == (2.5, 300.0, 1.1, 5000)
    assert (validation["pulse_amplitude"], validation["pulse_width"]) == (10.0, 3)  # ±10 V, 0.1 ms at 30 kHz
    assert ident["methods"] == ["sandwich", "hammerstein", "pi", "arx"]

    tracking = {run["ref"]: run for run in specs["xt2013-tracking"]["runs"]}
    assert tracking["sandwich_imc"]["axes"]["x"]["controller"]["a_f"] == 0.355
    assert tracking["hammerstein_imc"]["axes"]["x"]["controller"]["a_f"] == 0.517
    for ref in ("pid", "ff_pid", "hammerstein_imc", "sandwich_imc", "sandwich_imc_xy"):
        for axis, axis_spec in tracking[ref]["axes"].items():
            assert axis_spec["initial_offset_um"] == 3.0
            params = axis_spec["reference"]["params"]
            assert (params["amplitude_um"], params["f"], params["offset_um"]) == (15.0, 150.0, 10.0)
            assert params["phase"] == pytest.approx(-math.pi / 4, abs=1e-15)
            assert params.get("shift", 0) == (79 if axis == "y" else 0)
    # PID and feedforward-PID are tuned alike: Ziegler–Nichols (classic rule) on the identified sandwich model.
    pid, ff_pid = tracking["pid"]["axes"]["x"]["controller"], tracking["ff_pid"]["axes"]["x"]["controller"]
    assert (pid["tuning"], pid["model"]) == ("ziegler_nichols", "run:ident/x/sandwich")
    assert (ff_pid["tuning"], ff_pid["tuning_model"], ff_pid["model"]) == (
        "ziegler_nichols", "run:ident/x/sandwich", "run:ident/x/hammerstein")
    resolved = resolve_controller({**pid, "model": exact_model("x").to_json()}, None, None)
    exact = ziegler_nichols(exact_model("x"))
    assert (resolved["kp"], resolved["ki"], resolved["kd"]) == (exact.kp, exact.ki, exact.kd)


@pytest.mark.parametrize("edit, field", [
    (lambda s: s.pop("name"), "name"),
    (lambda s: s.update(name="has space"), "name"),
    (lambda s: s.update(runs=[]), "runs"),
    (lambda s: s["runs"][1].update(kind="sweep"), "runs.1.kind"),
    (lambda s: s["runs"][1].pop("stage"), "runs.1.stage"),
    (lambda s: s["runs"][1].update(ref="ident"), "runs.1.ref"),
    (lambda s: s["runs"][1]["axes"]["x"]["controller"].update(model="run:ident/z/sandwich"),
     "runs.1.axes.x.controller.model"),
    (lambda s: s["runs"][1]["axes"]["x"]["controller"].update(model="run:ident/x/pi"),
     "runs.1.axes.x.controller.model"),
    (lambda s: s["runs"][1]["axes"]["x"]["controller"].update(model="run:later/x/sandwich"),
     "runs.1.axes.x.controller.model"),
    (lambda s: s["runs"][1]["axes"]["x"]["controller"].update(model="run:ident/sandwich"),
     "runs.1.axes.x.controller.model"),
])
def test_structure_errors_name_the_field(specs, edit, field):
    from experiments.specs import check_structure

    spec = copy.deepcopy(specs["xt2013-tracking"])
    edit(spec)
    with pytest.raises(SpecError) as error:
        check_structure(spec)
    assert str(error.value).startswith(field + ":")


def test_bad_toml_is_an_error_naming_the_source():
    with pytest.raises(SpecError, match="^mine.toml: not valid TOML"):
        parse_batch("name = \n", source="mine.toml")
