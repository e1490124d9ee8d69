"""schemathesis against the real stack: every operation of the OpenAPI schema, every check.

The stack (``piezolab up`` on free ports, one simulated stage) answers cases that
schemathesis derives from the schema: valid ones, and invalid ones (coverage and negative
generation). Every response must be what the schema documents (status, content type,
headers, body), no case may be a server error, an invalid body must be refused and a 405
must carry ``Allow``. The number of examples per operation is bounded (``MAX_EXAMPLES``),
so the suite stays minutes, not hours; the seed is fixed so a failure can be replayed.

One check is told about the bus: a request can be valid by its schema and still name a
stage, dataset or model that is not on the bus (``"stage": "0"``), or an axis without a
stage. The backend answers those 422 naming the field, which ``positive_data_acceptance``
is told to expect (404 and 409 it expects already). Every other check keeps its defaults.
"""

from __future__ import annotations

import json
import tempfile
import urllib.request

import pytest
import schemathesis
from schemathesis.checks import CHECKS, load_all_checks
from schemathesis.config import SchemathesisConfig

from backend.app import create_app
from services.launch import free_port, start_service, stop_process
from services.settings import Settings

pytestmark = pytest.mark.service

MAX_EXAMPLES = 25
SEED = 20261217
CONFIG = {
    "seed": SEED,
    "generation": {"max-examples": MAX_EXAMPLES, "mode": "all"},
    "checks": {"positive_data_acceptance": {"expected-statuses": ["2XX", "3XX", "401", "403", "404", "409", "422"]}},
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


def _openapi_document() -> dict:
    """The schema the backend serves at /api/openapi.json (built without serving: no bus, no lifespan).

    schemathesis parametrizes at collection time, before any fixture runs; the cases are
    sent to the real backend of the ``backend`` fixture (``base_url``).
    """
    with tempfile.TemporaryDirectory() as data_dir:  # create_app writes the API token there
        return create_app(Settings(data_dir=data_dir)).openapi()


schema = schemathesis.openapi.from_dict(_openapi_document(), config=SchemathesisConfig.from_dict(CONFIG))
load_all_checks()
ALL_CHECKS = CHECKS.get_all()


def test_the_served_schema_is_the_one_fuzzed(backend):
    with urllib.request.urlopen(f"{backend}/api/openapi.json", timeout=30) as response:
        assert json.loads(response.read()) == _openapi_document()


@schema.parametrize()
def test_every_operation_answers_as_documented(case, backend):
    case.call_and_validate(base_url=backend, checks=ALL_CHECKS)
