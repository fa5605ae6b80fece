"""Property-based fuzzing with schemathesis against the service's own OpenAPI document: positive and
negative examples for every operation, sent to a real ``fusion-planner serve``; no 5xx, and every answer
(status, content type, headers, body) conforms to the schema. Bounded: a fixed number of examples per
operation, derandomized so CI runs are repeatable."""

from __future__ import annotations

import hypothesis
import schemathesis
from schemathesis import checks

from service.app import create_app
from service.config import Settings

# the document is the app's own (built without starting anything); the requests go to the real server
schema = schemathesis.openapi.from_dict(create_app(Settings()).openapi())

CHECKS = [checks.not_a_server_error, checks.status_code_conformance, checks.content_type_conformance,
          checks.response_headers_conformance, checks.response_schema_conformance,
          checks.negative_data_rejection]
# Not checked: positive_data_acceptance. A schema-valid request is still refused when it names a map that
# does not exist (404 map_not_found) or a start outside the map (422): both documented answers.


@schema.parametrize()
@hypothesis.settings(max_examples=30, deadline=None, derandomize=True, database=None,
                     suppress_health_check=list(hypothesis.HealthCheck))
def test_api_conforms_to_its_schema(case, server: str) -> None:
    case.call_and_validate(base_url=server, checks=CHECKS, timeout=30)

