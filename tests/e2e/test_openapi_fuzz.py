"""schemathesis against the real stack: every operation of the OpenAPI schema, every check.

The stack (``piezolab up`` on free ports, one simulated stage) answers cases that
schemathesis derives from the schema: valid ones, and invalid ones (coverage and negative
generation). Every response must be what the schema documents (status, content type,
headers, body), no case may be a server error, an invalid body must be refused and a 405
must carry ``Allow``. The number of examples per operation is bounded (``MAX_EXAMPLES``),
so the suite stays minutes, not hours; the seed is fixed so a failure can be replayed.

A valid request must not be refused with 422: a 422 for a body the schema calls valid means
the schema is looser than the server's checks, and the schema is what clients (and the
console's types) are written against. ``positive_data_acceptance`` expects 2XX, 3XX, 401,
403, 404 (an id that does not exist) and 409 (busy, not ready). The only 422s it lets
through are those of ``STATE_DEPENDENT``, per operation and per field: rules that depend
on what is on the bus (a stage, dataset or model that is not there) or on the stage (its
axes, ranges, sample rate, capabilities), or that tie fields together in a way JSON
Schema cannot say. Every other 422 of valid data fails the test, naming the field, except
the few of ``NOT_YET_IN_THE_SCHEMA``: known gaps of schemas this test's change does not own,
each to be removed once its schema says it.

So that the run checks behind the stage lookup are reached, ``POST /api/runs/check``
(which queues nothing) is sent valid specs on the stack's own stage and axes; the other
operations get what schemathesis generates (a stage id it makes up is not on the bus).

The document itself is checked too: valid OpenAPI 3.1, every Schema Object valid JSON
Schema 2020-12 (the OAS 3.1 dialect), every ``$ref`` resolving.
"""

from __future__ import annotations

import json
import re
import tempfile
import urllib.request

import jsonschema_rs  # schemathesis's own validator (a dependency of it, no package of ours)
import pytest
import schemathesis
from schemathesis.checks import CHECKS, load_all_checks
from schemathesis.config import SchemathesisConfig
from schemathesis.openapi.checks import RejectedPositiveData
from schemathesis.specs.openapi.checks import positive_data_acceptance
from schemathesis.specs.openapi.definitions import OPENAPI_31_VALIDATOR

from backend.app import create_app
from stack.launch import free_port, start_service, stop_process
from stack.settings import Settings

pytestmark = pytest.mark.service

MAX_EXAMPLES = 25
SEED = 20261217
CONFIG = {
    "seed": SEED,
    "generation": {"max-examples": MAX_EXAMPLES, "mode": "all"},
    "checks": {"positive_data_acceptance": {"expected-statuses": ["2XX", "3XX", "401", "403", "404", "409"]}},
}
# The operation whose valid cases get the stack's stage and axes (it checks without queueing).
ON_THE_STAGE = "POST /api/runs/check"

_NOT_ON_THE_BUS = r"no stage '.*' answered on the bus"
# A run spec's signal: an identification record or a tracking reference.
_SIGNAL = r"axes\.[^.]+\.(reference|signals\.(degenerate|sweep|validation|heldout|extra\.\d+))"

# Per operation: (field, message) patterns of the 422s that valid data may get, each for a
# reason the schema cannot express. A refusal passes when every field it names matches one.
# An identification's options are the settings of the methods it names (a rule between method(s)
# and options): the sandwich procedure's, or an estimator's constructor's, checked by
# piezolab.identify.procedure.check_options before anything is queued.
_OPTIONS = (r"options(\.[\w.]+)?", r".*")

STATE_DEPENDENT: dict[str, list[tuple[str, str]]] = {
    # The stage must be on the bus (the schema says what a stage id looks like, not which exist).
    "POST /api/runs": [("stage", _NOT_ON_THE_BUS), _OPTIONS],
    "POST /api/batches": [
        (r"runs\.\d+\.stage", _NOT_ON_THE_BUS),
        (r"runs\.\d+\." + _OPTIONS[0], _OPTIONS[1]),
        # A ref is unique within its batch: JSON Schema cannot say a field is unique across items.
        (r"runs\.\d+\.ref", r"names an earlier run of this batch already"),
    ],
    ON_THE_STAGE: [
        # The stage's own: its axes (the body's axis names are the stage's, but a spec may name
        # more axes than it has), its capabilities, the controllers it hosts, its ranges (V, µm),
        # its sample rate (a signal's Nyquist limit) and its max_samples.
        (r"axes\.[^.]+", r"has no axis"),
        ("stage", r"cannot play waveforms"),
        ("placement", r"cannot run a (colocated|remote) loop"),
        (r"axes\.[^.]+\.controller\.type", r"cannot host a \w+ controller co-located"),
        ("axes", r"samples in all; the limit is \d+"),
        (r"axes\.[^.]+\.repeat", r"passes of \d+ samples are \d+ samples; the limit is \d+"),
        (r"axes\.[^.]+\.initial_offset_um", r"outside the axis' stroke"),
        (_SIGNAL + r"\.params\.n_samples", r"exceeds the maximum of \d+ samples"),
        (_SIGNAL + r"\.(params\.\w+|samples)",
         r"the range (maximum|minimum)|should be at most|itself is (above|below) it|Nyquist|not finite"),
        # Between fields: a tracking run's axes play references of one length; a signal's
        # parameters have rules between them (piezolab/_signal_params.py: m_A > 2·m_f, f_max > f_min,
        # high > low, step_at < n_samples, pulses that fit the record).
        ("axes", r"every axis' reference \(all its passes\) must have the same length"),
        (_SIGNAL + r"\.params\.\w+", r"must exceed|shorter than pulse_width|is not inside the record of n_samples"),
        # A controller's JSON: its parameters are its constructor's (piezolab.control), checked by
        # building it on the run's reference (rules between them, e.g. u_min < u_max, and a model
        # of the kind it needs, which must exist on the ident service).
        (r"axes\.[^.]+\.controller(\.(?!type$)[\w.]+)?", r".*"),
        _OPTIONS,
    ],
    "POST /api/models": [
        _OPTIONS,
        # The datasets must exist (the ident service's store); a sandwich needs its step-1 record
        # (a rule between method and datasets).
        (r"datasets\.(degenerate|sweep|heldout|extra\.\d+)|validation", r"dataset '.*' not found"),
        ("datasets.degenerate", r"a sandwich needs the degenerated"),
    ],
    "POST /api/datasets": [
        # The file's content: a CSV needs fs (an MCAP log records it); a file that is neither.
        ("fs", r"a CSV file does not say its sample rate"),
        ("file", r".*"),
    ],
    "POST /api/signals/preview": [
        ("stage", r"is not on the bus \((?!id '.*' must match)"),  # a valid id no stage answers to
        ("axis", r"has no axis"),
        # Between fields: an axis names an axis of the stage given beside it.
        ("axis", r"an axis needs a stage"),
        # Between fields too: the signal's parameters against each other (as for runs, above), against
        # the body's fs (Nyquist; samples that are not finite when fs is far too low for the
        # parameters) and against the range the preview checks (the stage's, or the xt-stage's).
        (r"params\.(\w+|samples)", r"the range (maximum|minimum)|should be at most|itself is (above|below) it|Nyquist"
                                    r"|not finite|must exceed|shorter than pulse_width|is not inside the record of "
                                    r"n_samples|exceeds the maximum of \d+ samples"),
    ],
}
# Where the schema is still looser than the check, in a file whose schema this test does not
# own; each entry goes when its schema says it (backend/routes/signals.py ``PreviewRequest``:
# ``type`` a Literal of the signal types, ``fs`` gt=0, ``stage`` a key chunk like a run's, and
# ``params`` per type like backend/runs/schemas.py ``SignalSpec``; backend/routes/datasets.py:
# ``fs`` is a form field, which cannot be null, but the schema says ``number | null``).
NOT_YET_IN_THE_SCHEMA: dict[str, list[tuple[str, str]]] = {
    "POST /api/datasets": [("fs", r"Input should be a valid number")],
}


@pytest.fixture(scope="module")
def backend(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("var"), zenoh_port=free_port(), http_port=free_port(),
                        viser_port=free_port(), extra_stages=[])
    process = start_service("up", settings, ready_line="piezolab is up", timeout_s=240)
    try:
        yield f"http://127.0.0.1:{settings.http_port}"
    finally:
        stop_process(process, timeout_s=30)


@pytest.fixture(scope="module")
def stage(backend) -> dict:
    """The stack's own stage, as GET /api/stages lists it (first)."""
    with urllib.request.urlopen(f"{backend}/api/stages", timeout=30) as response:
        return json.loads(response.read())["data"][0]


def _openapi_document() -> dict:
    """The schema the backend serves at /api/openapi.json (built without serving: no bus, no lifespan).

    schemathesis parametrizes at collection time, before any fixture runs; the cases are
    sent to the real backend of the ``backend`` fixture (``base_url``).
    """
    with tempfile.TemporaryDirectory() as data_dir:  # create_app writes the API token there
        return create_app(Settings(data_dir=data_dir)).openapi()


def _fields(response) -> list[tuple[str, str]]:
    try:
        body = response.json()
        return [(field["field"], field["message"]) for field in body["error"]["fields"]]
    except (ValueError, KeyError, TypeError):
        return []


def _explained(label: str, fields: list[tuple[str, str]]) -> bool:
    """Every field of the refusal is one the schema cannot speak for (``STATE_DEPENDENT``)."""
    rules = STATE_DEPENDENT.get(label, []) + NOT_YET_IN_THE_SCHEMA.get(label, [])
    return bool(fields) and all(any(re.fullmatch(field_rule, field) and re.search(message_rule, message)
                                    for field_rule, message_rule in rules) for field, message in fields)


@schemathesis.check
def positive_data_acceptance_but_state(ctx, response, case):
    """``positive_data_acceptance`` (422 is not among its expected statuses), except for the 422s of
    ``STATE_DEPENDENT``: a valid request refused for any other reason fails, naming its fields."""
    try:
        return positive_data_acceptance(ctx, response, case)
    except RejectedPositiveData as failure:
        fields = _fields(response)
        if response.status_code == 422 and _explained(case.operation.label, fields):
            return None
        named = "; ".join(f"{field}: {message}" for field, message in fields) or response.text[:300]
        failure.message += (f"\nThe schema is looser than the check ({named}): say it in the schema, or, when the "
                            f"rule depends on state the schema cannot express, in STATE_DEPENDENT")
        raise


schema = schemathesis.openapi.from_dict(_openapi_document(), config=SchemathesisConfig.from_dict(CONFIG))
load_all_checks()
ALL_CHECKS = [check for check in CHECKS.get_all() if check is not positive_data_acceptance]
assert positive_data_acceptance_but_state in ALL_CHECKS


def _schema_objects(node, path: str = ""):
    """(path, Schema Object) of every schema in the document: components and inline ones."""
    if isinstance(node, dict):
        for key, value in node.items():
            where = f"{path}/{key}"
            if key == "schema" and isinstance(value, dict):
                yield where, value
            elif path == "/components/schemas":
                yield where, value
            else:
                yield from _schema_objects(value, where)
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from _schema_objects(value, f"{path}/{i}")


def _refs(node):
    if isinstance(node, dict):
        if isinstance(node.get("$ref"), str):
            yield node["$ref"]
        for value in node.values():
            yield from _refs(value)
    elif isinstance(node, list):
        for value in node:
            yield from _refs(value)


def test_the_document_is_valid_openapi_3_1():
    document = _openapi_document()
    assert re.fullmatch(r"3\.1\.\d+", document["openapi"]), document["openapi"]
    # The OAS 3.1 schema (the document's structure; it leaves Schema Objects to their dialect).
    errors = [f"/{'/'.join(map(str, error.instance_path))}: {error.message}"
              for error in OPENAPI_31_VALIDATOR.iter_errors(document)]
    assert errors == []
    # Every Schema Object against JSON Schema 2020-12's meta-schema, the OAS 3.1 dialect's base
    # (its extra keywords, discriminator, xml, externalDocs and example, are annotations there).
    # Tuples are prefixItems (AxisInfo's ranges): 2020-12, valid OAS 3.1.
    schemas = list(_schema_objects(document))
    assert len(schemas) > 50
    invalid = []
    for where, node in schemas:
        try:
            jsonschema_rs.meta.validate({"$schema": "https://json-schema.org/draft/2020-12/schema", **node})
        except jsonschema_rs.ValidationError as error:
            invalid.append(f"{where}: {error.message}")
    assert invalid == []
    # Every $ref names a component that exists.
    components = document["components"]["schemas"]
    dangling = {ref for ref in _refs(document) if ref.removeprefix("#/components/schemas/") not in components}
    assert dangling == set()
    schema.validate()  # and schemathesis takes it as valid


def test_the_served_schema_is_the_one_fuzzed(backend):
    with urllib.request.urlopen(f"{backend}/api/openapi.json", timeout=30) as response:
        assert json.loads(response.read()) == _openapi_document()


def _on_the_stage(case, stage: dict) -> None:
    """A valid run spec of ``ON_THE_STAGE`` on the stack's stage, its axes named as the stage's
    (still valid: a stage id is any key chunk, an axis name any string)."""
    if case.operation.label != ON_THE_STAGE or case.meta is None or not case.meta.generation.mode.is_positive:
        return
    if isinstance(case.body, dict):
        case.body["stage"] = stage["id"]
        if isinstance(case.body.get("axes"), dict):
            names = [axis["name"] for axis in stage["axes"]]
            case.body["axes"] = dict(zip(names, case.body["axes"].values()))


@schema.parametrize()
def test_every_operation_answers_as_documented(case, backend, stage):
    _on_the_stage(case, stage)
    case.call_and_validate(base_url=backend, checks=ALL_CHECKS)
