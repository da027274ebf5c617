"""The upload endpoint against hostile stations: always a 4xx or a 202, never a 5xx.

Real HTTP to the app under uvicorn, with multipart bodies built byte by byte
(:func:`benchmarks.reliability.corpus.multipart`) so file names can be
non-UTF-8, hold NUL, CR/LF or path tricks. No worker runs here: a job that is
accepted is deleted again, and the test checks that the only file it made is
``jobs/<id>/input.<ply|xyz>`` inside the storage.
"""

from __future__ import annotations

import random
import re
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from benchmarks.reliability.corpus import HOSTILE_NAMES, MUTATIONS, multipart, seeds, with_extension
from harness.files import tree
from harness.jobs import TINY_JOB

SEEDS = seeds()
EXAMPLES = settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
FIELDS = {k.encode(): v.encode() for k, v in TINY_JOB.items()}
JOB_ID = re.compile(r"[0-9a-f]{32}")


@pytest.fixture(scope="module")
def client(api):
    with api.client() as c:
        yield c


def post(client, body: bytes, content_type: str):
    return client.post("/v1/jobs", content=body, headers={"Content-Type": content_type})


def check_outcome(api, client, response, before: list[str]) -> None:
    """4xx with a reason, or 202 whose only trace is its stored input (then deleted)."""
    assert response.status_code < 500, response.text
    assert response.status_code in (202, 400, 409, 413, 415, 422), response.text
    detail = response.json().get("detail")
    if response.status_code != 202:
        assert detail, "a refusal says why"
        assert tree(api.storage_root) == before
        return
    job_id = response.json()["id"]
    assert JOB_ID.fullmatch(job_id)
    new = sorted(set(tree(api.storage_root)) - set(before))
    assert len(new) == 1 and re.fullmatch(rf"jobs/{job_id}/input\.(ply|xyz|las|laz|e57|obj|off)", new[0]), new
    assert client.delete(f"/v1/jobs/{job_id}").status_code == 204


@st.composite
def hostile_uploads(draw):
    seed = draw(st.sampled_from(sorted(SEEDS)))
    data = SEEDS[seed]
    rnd = random.Random(draw(st.integers(0, 2**32)))
    for mutation in draw(st.lists(st.sampled_from(MUTATIONS), max_size=2)):
        data = mutation(data, rnd)
    name = draw(st.one_of(st.sampled_from(HOSTILE_NAMES), st.binary(max_size=300)))
    if draw(st.booleans()):
        name = with_extension(name, seed)
    return name.replace(b'"', b"'"), data


@EXAMPLES
@given(hostile_uploads())
def test_hostile_file_and_name_get_a_4xx_or_a_clean_job(api, client, drawn):
    name, data = drawn
    before = tree(api.storage_root)
    body, ctype = multipart(FIELDS, name, data)
    check_outcome(api, client, post(client, body, ctype), before)


field_names = st.one_of(st.sampled_from(sorted(FIELDS) + [b"format", b"file", b"label"]), st.binary(max_size=40))
field_values = st.one_of(
    st.sampled_from([b"nan", b"inf", b"-1", b"1e999", b"0", b"99999999999999999999", b"", b"\xff\xfe", b"sharp"]),
    st.binary(max_size=200),
)


@EXAMPLES
@given(st.dictionaries(field_names, field_values, max_size=8))
def test_hostile_parameters_get_a_4xx_or_a_clean_job(api, client, fields):
    fields = {k.replace(b'"', b"'"): v for k, v in fields.items() if k != b"file"}
    before = tree(api.storage_root)
    body, ctype = multipart({**FIELDS, **fields}, b"cube.ply", SEEDS["binary.ply"])
    check_outcome(api, client, post(client, body, ctype), before)


@EXAMPLES
@given(
    st.binary(max_size=4000),
    st.sampled_from(
        [
            "multipart/form-data; boundary=hostile-boundary-7d1f",
            "multipart/form-data",
            "multipart/form-data; boundary=",
            "application/json",
            "text/plain",
            'multipart/form-data; boundary="x"; charset=klingon',
        ]
    ),
)
def test_malformed_bodies_get_a_4xx(api, client, body, ctype):
    before = tree(api.storage_root)
    check_outcome(api, client, post(client, body, ctype), before)


@pytest.mark.parametrize("name", HOSTILE_NAMES, ids=lambda n: repr(n)[:40])
def test_a_client_file_name_never_becomes_a_path(api, client, tmp_path, name):
    """Whatever the name, the scan is stored as jobs/<id>/input.<fmt>, and the name is only data."""
    before = tree(api.storage_root)
    escaped_before = tree(Path("/tmp"))
    body, ctype = multipart({**FIELDS, b"format": b"ply"}, name.replace(b'"', b"'"), SEEDS["binary.ply"])
    response = post(client, body, ctype)
    if len(name) > 4000:  # past the multipart parser's header limit: refused whole
        assert response.status_code == 400 and "header" in response.json()["detail"]
        return check_outcome(api, client, response, before)
    assert response.status_code == 202, response.text
    stored = response.json()["input"]["filename"]
    assert "/" not in stored and "\\" not in stored and len(stored) <= 255
    assert all(c.isprintable() for c in stored), "no NUL, CR/LF or other control character is kept"
    check_outcome(api, client, response, before)
    assert "escaped.ply" not in " ".join(tree(Path("/tmp"))) or "escaped.ply" in " ".join(escaped_before)
