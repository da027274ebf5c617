"""JobParams (selfsample/params.py), the one model of job options: what it accepts and what it refuses.

``callback_url``: its shape is checked here; which hosts may be called is not
(the deployment's allow-list, checked by the service)."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from selfsample.params import JobParams


def test_unknown_post_filter_is_a_validation_error():
    with pytest.raises(ValidationError, match="post_filter"):
        JobParams(post_filter="median")
    with pytest.raises(ValidationError, match="post_filter_passes"):
        JobParams(post_filter_passes=0)


@pytest.mark.parametrize(
    "url", ["http://127.0.0.1:8080/hook", "https://station-7.lab/jobs/done?site=3", "http://[::1]:9000/"]
)
def test_http_and_https_urls_are_accepted_unchanged(url):
    assert JobParams(callback_url=url).callback_url == url


@pytest.mark.parametrize(
    "url, reason",
    [
        ("ftp://station/hook", "http:// or https://"),
        ("file:///etc/passwd", "http:// or https://"),
        ("station-7.lab/hook", "http:// or https://"),
        ("http:///hook", "must name a host"),
        ("https://user:pw@station/hook", "credentials"),
        ("http://station:99999/", "not a valid URL"),
        ("http://station/a b", "spaces or control characters"),
        ("http://station/\r\nX-Injected: 1", "spaces or control characters"),
    ],
)
def test_other_urls_are_refused_with_a_reason(url, reason):
    with pytest.raises(ValidationError, match=reason):
        JobParams(callback_url=url)


def test_noisy_modes_default_to_the_plane_loss_and_sparse_to_plain_distances():
    assert JobParams(mode="sharp").resolved().chamfer == "plane"
    assert JobParams(mode="denoise").resolved().chamfer == "plane"
    assert JobParams(mode="sparse").resolved().chamfer == "plain"
    assert JobParams(mode="sparse", chamfer="squared").resolved().chamfer == "squared"
    with pytest.raises(ValidationError, match="chamfer"):
        JobParams(chamfer="hausdorff")


def test_synthesis_factor_defaults_to_two_in_sharp_mode_and_is_bounded():
    assert JobParams(mode="sharp").resolved().synthesis_factor == 2.0
    assert JobParams(mode="denoise").resolved().synthesis_factor == 1.0
    assert JobParams(mode="sharp", synthesis_factor=1).resolved().synthesis_factor == 1.0
    for bad in (0.1, 9, -1):
        with pytest.raises(ValidationError, match="synthesis_factor"):
            JobParams(synthesis_factor=bad)
