"""Every error answers in one shape: an RFC 9457 problem whose ``detail`` a person can read."""

from __future__ import annotations

import pytest

from harness.api import serve_app, stop_app
from harness.jobs import TINY_JOB
from harness.shapes import write_cube

PROBLEM = "application/problem+json"


def assert_problem(response, status: int, title: str) -> dict:
    """The answer is a problem for ``status``; its body is returned for more checks."""
    assert response.status_code == status, response.text
    assert response.headers["content-type"] == PROBLEM
    body = response.json()
    assert body["type"] == "about:blank" and body["title"] == title and body["status"] == status
    assert isinstance(body["detail"], str) and body["detail"]
    return body


@pytest.fixture(scope="module")
def ply(tmp_path_factory) -> bytes:
    return write_cube(tmp_path_factory.mktemp("scan") / "cube.ply").read_bytes()


def test_unknown_job_is_a_404_problem_naming_the_id(api):
    with api.client() as c:
        body = assert_problem(c.get("/v1/jobs/nope"), 404, "Not Found")
    assert body == {"type": "about:blank", "title": "Not Found", "status": 404, "detail": "no job 'nope'"}


def test_missing_key_is_a_401_problem_that_still_names_the_header(api):
    with api.client(key=None) as c:
        r = c.get("/v1/jobs")
    body = assert_problem(r, 401, "Unauthorized")
    assert "X-API-Key" in body["detail"] and r.headers["www-authenticate"] == "X-API-Key"


def test_invalid_query_is_a_422_problem_listing_each_field_in_errors(api):
    with api.client() as c:
        body = assert_problem(c.get("/v1/jobs", params={"limit": 0, "offset": -1}), 422, "Unprocessable Entity")
    by_field = {e["field"]: e for e in body["errors"]}
    assert set(by_field) == {"limit", "offset"}
    assert by_field["limit"]["loc"] == ["query", "limit"] and by_field["limit"]["type"] == "greater_than_equal"
    assert body["detail"] == "; ".join(f"{e['field']}: {e['msg']}" for e in body["errors"])


def test_invalid_job_parameters_are_a_422_problem_with_one_error_per_field(api, ply):
    with api.client() as c:
        r = c.post(
            "/v1/jobs",
            files={"file": ("cube.ply", ply)},
            data={**TINY_JOB, "points": "-5", "p_target": "0.1", "p_source": "0.9"},
        )
    body = assert_problem(r, 422, "Unprocessable Entity")
    fields = [e["field"] for e in body["errors"]]
    assert "points" in fields and all(e["loc"][0] == "body" for e in body["errors"])
    assert "points: Input should be greater than or equal to 1" in body["detail"]
    assert all(not e["msg"].startswith("Value error") for e in body["errors"])


def test_string_refusal_of_an_upload_is_a_problem_without_errors(api):
    with api.client() as c:
        r = c.post("/v1/jobs", content=b"{}", headers={"Content-Type": "application/json"})
    body = assert_problem(r, 415, "Unsupported Media Type")
    assert "multipart/form-data" in body["detail"] and "errors" not in body


def test_wrong_method_is_a_405_problem_with_the_paths_methods(api):
    with api.client() as c:
        r = c.put("/v1/jobs")
    body = assert_problem(r, 405, "Method Not Allowed")
    assert r.headers["allow"] == "GET, POST" and "GET, POST" in body["detail"]


def test_unknown_path_is_a_404_problem(api):
    with api.client() as c:
        assert_problem(c.get("/v2/nothing"), 404, "Not Found")


def test_unexpected_server_error_is_a_500_problem_without_a_traceback(service_settings):
    from service.app import create_app

    app = create_app(service_settings)

    @app.get("/boom")
    def boom() -> None:
        raise RuntimeError("secret internals")

    live = serve_app(service_settings, app)
    try:
        with live.client() as c:
            r = c.get("/boom")
    finally:
        stop_app(live)
    body = assert_problem(r, 500, "Internal Server Error")
    assert "server log" in body["detail"] and "secret" not in r.text and "Traceback" not in r.text
    assert r.headers["x-content-type-options"] == "nosniff"


def test_a_500_carries_the_same_security_headers_as_every_other_answer(service_settings):
    """A 500 leaves through Starlette's outermost middleware, past the security headers' one:
    the problem itself must carry them."""
    from service.app import create_app

    app = create_app(service_settings)

    @app.get("/boom")
    def boom() -> None:
        raise RuntimeError("secret internals")

    live = serve_app(service_settings, app)
    try:
        with live.client() as c:  # uvicorn closes the connection after a 500: one client each
            crashed = c.get("/boom")
        with live.client() as c:
            missing = c.get("/v1/jobs/no-such-job")
    finally:
        stop_app(live)
    assert_problem(crashed, 500, "Internal Server Error")
    assert_problem(missing, 404, "Not Found")
    for header in ("content-security-policy", "referrer-policy", "x-content-type-options"):
        assert crashed.headers[header] == missing.headers[header], header
    assert crashed.headers["content-security-policy"] == "default-src 'none'; frame-ancestors 'none'"
