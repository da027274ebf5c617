"""The OpenAPI schema the server serves says what the routes really answer."""

from __future__ import annotations

import pytest

PROBLEM_CONTENT = {"application/problem+json": {"schema": {"$ref": "#/components/schemas/Problem"}}}


@pytest.fixture(scope="module")
def schema(api) -> dict:
    with api.client(key=None) as c:
        r = c.get("/openapi.json")
    assert r.status_code == 200
    return r.json()


def operations(schema: dict):
    for path, ops in schema["paths"].items():
        for method, op in ops.items():
            yield f"{method.upper()} {path}", op


def test_every_error_response_is_documented_as_a_problem(schema):
    seen = 0
    for name, op in operations(schema):
        for code, response in op["responses"].items():
            if name == "GET /readyz" and code == "503":  # its readiness report
                assert response["content"]["application/json"]["schema"] == {"$ref": "#/components/schemas/Ready"}
            elif code[0] in "45":
                assert response["content"] == PROBLEM_CONTENT, (name, code)
                seen += 1
    assert seen > 30
    problem = schema["components"]["schemas"]["Problem"]
    assert set(problem["required"]) == {"title", "status", "detail"}
    assert problem["properties"]["detail"]["type"] == "string"
    assert problem["properties"]["errors"]["items"] == {"$ref": "#/components/schemas/FieldError"}
    assert "HTTPValidationError" not in schema["components"]["schemas"]


def test_routes_document_only_the_codes_they_answer(schema):
    paths = schema["paths"]
    codes = {name: set(op["responses"]) for name, op in operations(schema)}
    assert codes["GET /v1/jobs"] == {"200", "401", "422", "503"}
    assert codes["GET /v1/jobs/{job_id}"] == {"200", "401", "404", "410", "503"}
    assert codes["POST /v1/jobs/{job_id}/cancel"] == {"202", "401", "404", "409", "410", "503"}
    assert codes["DELETE /v1/jobs/{job_id}"] == {"204", "401", "404", "409", "410", "503"}
    assert {"404", "410"}.isdisjoint(codes["POST /v1/jobs"])
    assert {"400", "409", "413", "415", "422", "429", "507"} <= codes["POST /v1/jobs"]
    assert "422" in codes["GET /v1/jobs/{job_id}/result"]  # ?format= can be wrong
    assert paths["/healthz"]["get"]["responses"].keys() == {"200"}


def test_accepted_job_documents_its_location_and_retry_after_headers(schema):
    accepted = schema["paths"]["/v1/jobs"]["post"]["responses"]["202"]
    assert accepted["content"]["application/json"]["schema"] == {"$ref": "#/components/schemas/JobView"}
    headers = accepted["headers"]
    assert headers["Location"]["required"] is True and headers["Location"]["schema"] == {"type": "string"}
    assert headers["Retry-After"]["schema"] == {"type": "integer"} and not headers["Retry-After"].get("required")
    assert "Idempotent-Replayed" in headers
    busy = schema["paths"]["/v1/jobs"]["post"]["responses"]["429"]
    assert busy["headers"]["Retry-After"]["schema"] == {"type": "integer"}
    polled = schema["paths"]["/v1/jobs/{job_id}"]["get"]["responses"]["200"]
    assert polled["headers"]["Retry-After"]["schema"] == {"type": "integer"}


def test_upload_form_shows_the_modes_default_and_description(schema):
    from selfsample.params import JobParams

    form = schema["paths"]["/v1/jobs"]["post"]["requestBody"]["content"]["multipart/form-data"]["schema"]
    mode = form["properties"]["mode"]
    field = JobParams.model_fields["mode"]
    assert mode["default"] == field.default.value and mode["description"] == field.description
    assert mode["enum"] == ["sharp", "sparse", "denoise"]
    assert form["required"] == ["file"]


def test_docs_pages_are_not_operations_of_the_schema(schema):
    assert not {"/docs", "/redoc", "/"} & set(schema["paths"])
