"""The control runner's repeated references and compound certificate, on the real executor and cc-actuator.

The loop runs in the stage executor in this process (the co-located placement without the
bus: tests/service and tests/e2e have that); the runner's resolution and scoring are the
ones the control service runs.
"""

from __future__ import annotations

import numpy as np
import pytest

from backend.errors import ApiError
from backend.runs.plan import tracking_references
from backend.runs.schemas import TrackingRunCreate
from piezolab.control import controller_from_json
from piezolab.control.certificate import approximation_error, replay
from piezolab.metrics import tracking_metrics
from piezolab.models import LTIModel, SecondOrderModel
from piezolab.plants.cc_actuator import CC_PARAMETERS
from services.bus.messages import AxisInfo, StageInfo
from services.control.messages import TrackingRequest
from services.control.runner import reference_passes, resolve_controller, score
from services.stage.driver import SimulatedStageDriver
from services.stage.executor import Executor

FS = 30000.0
PASS = 3000  # 0.1 s of the XT reference per pass: short, yet the network visibly learns over passes
# CC eq. 3's linear part of cc-actuator (PLANT.md), as the friction-free fit gives it (test_second_order_method)
MODEL = SecondOrderModel(2.0e5, 12.6, 0.02, FS).to_json()
STAGE = StageInfo(id="cc1", plant="cc-actuator", simulated=True, sample_rate=FS,
                  axes=[AxisInfo(name="x", input_range=(0.0, 10.0), output_range=(0.0, 50.0), sensor_range=(0.0, 60.0))],
                  max_samples=20_000, watchdog_ms=50.0, capabilities=["colocated_loop"])


def tracking_request(controller: dict, repeat: int, n_samples: int = PASS) -> TrackingRequest:
    return TrackingRequest.model_validate(
        {"stage": "cc1", "axes": {"x": {"controller": controller, "repeat": repeat,
                                        "reference": {"type": "xt_reference", "params": {"n_samples": n_samples}}}}})


def run_on_executor(request: TrackingRequest):
    """Resolve as the runner does, run co-located on a fresh cc-actuator stage, score as the runner does."""
    passes = reference_passes(request, STAGE)
    played = np.tile(passes["x"], request.axes["x"].repeat)
    spec = resolve_controller(request.axes["x"].controller, played, None, passes["x"])
    executor = Executor(SimulatedStageDriver("cc-actuator", seed=0))
    chunks = []
    outcome = executor.run_colocated({"x": controller_from_json(spec)}, played[:, None], reset=True,
                                on_chunk=lambda columns, start: chunks.append(columns))
    assert outcome.fault is None and outcome.n_samples == len(played)
    columns = {name: np.concatenate([c[name] for c in chunks]) for name in chunks[0]}
    return spec, passes, columns, score(request, {"x": spec}, passes, columns, 0, FS)["x"]


@pytest.fixture(scope="module")
def compound_runs():
    controller = {"type": "compound", "model": MODEL, "reference": "auto"}
    return {rbf: run_on_executor(tracking_request({**controller, "rbf": rbf}, repeat=3)) for rbf in (True, False)}


def test_repeat_scores_the_last_pass_and_reports_each_pass(compound_runs):
    spec, passes, columns, metrics = compound_runs[True]
    assert len(columns["x.measured"]) == 3 * PASS
    last = slice(2 * PASS, 3 * PASS)
    expected = tracking_metrics(passes["x"], columns["x.measured"][last], FS)
    assert {k: metrics[k] for k in expected} == expected
    assert metrics["passes"] == 3 and metrics["scored_pass"] == 3
    first = tracking_metrics(passes["x"], columns["x.measured"][:PASS], FS)
    assert metrics["per_pass_max_err_um"][0] == first["max_err_um"]
    assert metrics["per_pass_max_err_um"][-1] == metrics["max_err_um"]
    # the network learns over the passes: the last is better than the first
    assert metrics["per_pass_max_err_um"][-1] < metrics["per_pass_max_err_um"][0]


def test_a_single_pass_keeps_the_plain_metrics():
    _, passes, columns, metrics = run_on_executor(tracking_request({"type": "pid", "kp": 0.02, "ki": 0.05}, repeat=1))
    assert metrics == tracking_metrics(passes["x"], columns["x.measured"], FS)


def test_compound_gets_one_pass_and_its_linear_part_from_the_second_order_model(compound_runs):
    spec = compound_runs[True][0]
    assert len(spec["reference"]) == PASS
    assert (spec["k_over_T"], spec["c_over_T"], spec["m_over_T"]) == (2.0e5, 12.6, 0.02)
    assert "model" not in spec


def test_the_certificate_is_in_the_metrics_and_replays_the_run(compound_runs):
    spec, passes, columns, metrics = compound_runs[True]
    cert = metrics["certificate"]
    assert set(cert) >= {"gamma", "eta", "epsilon", "bound", "informative", "inside_bound", "units"}
    assert cert["gamma"] > 0 and cert["eta"] > 0
    assert cert["bound"] == pytest.approx(np.sqrt(cert["epsilon"] ** 2 / cert["eta"] / cert["gamma"]))
    assert cert["units"] == "X = [µm·ms, µm, µm/ms], u in V"
    assert cert["replay_max_diff_v"] == 0.0  # the replay is the stage's run, sample for sample
    assert cert["below_stroke"] is (cert["bound"] < 50.0)
    assert cert["radius_min"] <= cert["bound"]
    assert cert["radius_over_error"] == pytest.approx(cert["radius_min"] / cert["observed_max_err_um"])
    assert cert["informative"] is (cert["radius_over_error"] <= 10.0)
    assert cert["inside_bound"] is (cert["max_norm_X"] <= cert["bound"])


def test_epsilon_from_the_record_is_within_10_percent_of_the_plants_friction(compound_runs):
    # ε from the record uses the model and the measured/applied columns only; a simulated stage
    # also records the LuGre force, from which the true H = −F_h/T (T of PLANT.md) gives ε too.
    spec, passes, columns, metrics = compound_runs[True]
    replayed = replay(controller_from_json(spec), columns["x.reference"], columns["x.measured"])
    last = slice(2 * PASS + 300, 3 * PASS)  # after the first 10 ms of the last pass, as the certificate
    _, true_epsilon = approximation_error(replayed["features"][last], -columns["x.friction_n"][last] / CC_PARAMETERS.T)
    assert metrics["certificate"]["epsilon"] == pytest.approx(true_epsilon, rel=0.10)


def test_without_u3_the_certificate_has_no_network_and_a_larger_epsilon(compound_runs):
    with_rbf, without_rbf = compound_runs[True][3], compound_runs[False][3]
    assert without_rbf["certificate"]["gamma"] == with_rbf["certificate"]["gamma"]  # same (A, B, Q, R)
    assert without_rbf["certificate"]["epsilon"] > with_rbf["certificate"]["epsilon"]
    assert "u3 off" in without_rbf["certificate"]["epsilon_source"]
    assert without_rbf["max_err_um"] > with_rbf["max_err_um"]


def test_bad_compound_models_and_too_long_repeats_are_refused_naming_the_field():
    reference = np.full(100, 10.0)
    with pytest.raises(ValueError, match="controller.model: a compound controller needs a second_order model"):
        resolve_controller({"type": "compound", "model": LTIModel((0.0, 1.0)).to_json()}, reference, None)
    with pytest.raises(ValueError, match="controller.model: give either a model or k_over_T"):
        resolve_controller({"type": "compound", "model": MODEL, "k_over_T": 2e5}, reference, None)
    with pytest.raises(ValueError, match=r"axes.x.repeat: 7 passes of 3000 samples are 21000 samples; "
                                         r"the stage's limit is 20000"):
        reference_passes(tracking_request({"type": "pid", "kp": 0.02}, repeat=7), STAGE)


def test_the_backend_checks_the_repeated_length_at_submission():
    def spec(repeat):
        return TrackingRunCreate.model_validate(
            {"kind": "tracking", "stage": "cc1",
             "axes": {"x": {"controller": {"type": "pid", "kp": 0.02}, "repeat": repeat,
                            "reference": {"type": "xt_reference", "params": {"n_samples": PASS}}}}})

    refs = tracking_references(spec(3), STAGE, max_samples=20_000)
    assert len(refs["x"]) == 3 * PASS and np.array_equal(refs["x"][PASS:2 * PASS], refs["x"][:PASS])
    with pytest.raises(ApiError) as refused:
        tracking_references(spec(7), STAGE, max_samples=20_000)
    body = refused.value
    assert body.status_code == 422
    assert [(f.field, f.limit) for f in body.fields] == [("axes.x.repeat", 6)]
    with pytest.raises(ValueError, match="repeat"):
        spec(0)
