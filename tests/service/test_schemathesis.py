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



def _refs(node: object) -> set[str]:
    if isinstance(node, dict):
        return {node["$ref"]} if "$ref" in node else {r for v in node.values() for r in _refs(v)}
    if isinstance(node, list):
        return {r for v in node for r in _refs(v)}
    return set()


def test_every_reference_resolves_and_the_routes_reading_their_own_body_document_it() -> None:
    """Found by the session-13 routes audit: the patch route (which reads its body raw) documented it with a
    reference to ``#/components/schemas/Patch``, which nothing put in ``components``, so schemathesis sent
    that route no body at all; and it did not document the 503 / 504 a worker op answers."""
    doc = create_app(Settings()).openapi()
    known = {f"#/components/schemas/{name}" for name in doc["components"]["schemas"]}
    assert _refs(doc) <= known, _refs(doc) - known
    for path in ("/v1/maps/{map_id}/patches", "/v1/paths/validate"):
        assert [body.media_type for body in schema[path]["POST"].body] == ["application/json"], path
    responses = doc["paths"]["/v1/maps/{map_id}/patches"]["post"]["responses"]
    assert {"201", "404", "422", "503", "504"} <= set(responses), sorted(responses)


def test_every_example_in_the_document_fits_its_schema() -> None:
    """Found by the session-13 routes-audit audit: ThroughPosesResponse inherited PlanResponse's example,
    which has no ``legs`` or ``last_reached_index`` (both required), so /docs showed an answer the route
    never gives."""
    import jsonschema_rs

    doc = create_app(Settings()).openapi()
    components = doc["components"]["schemas"]

    def resolved(node: object) -> object:
        if isinstance(node, dict):
            if "$ref" in node:
                return resolved(components[node["$ref"].rsplit("/", 1)[1]])
            return {k: resolved(v) for k, v in node.items()}
        return [resolved(v) for v in node] if isinstance(node, list) else node

    schemas = list(components.items()) + [
        (f"{path} {content}", media["schema"]) for path, ops in doc["paths"].items() for op in ops.values()
        for content, media in op.get("requestBody", {}).get("content", {}).items()]
    checked = 0
    for name, node in schemas:
        full = resolved(node)
        for example in full.get("examples", []):
            errors = [e.message for e in jsonschema_rs.validator_for(full).iter_errors(example)]
            assert not errors, (name, errors)
            checked += 1
    assert checked >= 10
