"""Property-based fuzzing of the REST API (schemathesis over the app's own OpenAPI schema).

A real server (uvicorn + viser in this process) answers schema-valid and schema-violating requests
for every operation; no reply may be a 5xx, and every reply must match the schema it documents
(status code, content type, body). Bounded: a fixed number of examples per operation and mode.
"""

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from app.server import start

CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]
EXAMPLES = 60
"""Examples per operation and generation mode (schema-valid and schema-violating)."""


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory):
    running = start(port=0, workdir=tmp_path_factory.mktemp("fuzz"))
    yield running
    running.stop()


def _operations(server):
    schema = schemathesis.openapi.from_url(server.url + "openapi.json")
    return [result.ok() for result in schema.get_all_operations()]


def _fuzz(op, mode, base, jobs, seen):
    """Run EXAMPLES generated requests of one operation and mode, checking each reply."""

    @given(case=op.as_strategy(generation_mode=mode))
    @settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    def one(case):
        response = case.call(base_url=base, timeout=60)
        seen.append((op.label, response.status_code))
        try:
            case.validate_response(response, checks=CHECKS)
        finally:
            running = jobs.running()
            if running is not None:  # a valid /api/train started a job: stop it before the next one
                jobs.cancel(running.id)
                jobs.wait(running.id, timeout=120)

    one()


def test_no_request_gets_a_server_error_and_every_reply_fits_the_schema(fuzz_server, capsys):
    seen: list[tuple[str, int]] = []
    no_negative: list[str] = []
    operations = _operations(fuzz_server)
    assert {op.path for op in operations} >= {"/api/sample", "/api/grasp", "/api/train", "/api/demos/{name}"}
    for op in operations:
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            try:
                _fuzz(op, mode, fuzz_server.url.rstrip("/"), fuzz_server.state.jobs, seen)
            except Unsatisfiable:
                # Nothing in the request can violate the schema (no parameters, or a raw binary body).
                assert mode is GenerationMode.NEGATIVE, op.label
                no_negative.append(op.label)
    with capsys.disabled():
        print(f"\nfuzzed the API: {len(seen)} requests over {len({label for label, _ in seen})} operations; "
              f"status codes {sorted({code for _, code in seen})}; no schema-violating request exists for "
              f"{', '.join(no_negative)}")
    assert all(code < 500 for _, code in seen)
    assert len({label for label, _ in seen}) == len(operations)
