"""Which callback URLs the worker calls (worker/callback_urls.py): each refused form against a
listening socket on loopback that must see no connection, and the control that it would."""

from __future__ import annotations

import ipaddress
import time

import pytest
from pydantic import ValidationError

from harness.webhook_jobs import ended_job, webhook_settings
from harness.webhook_receiver import Listener
from worker import callback_urls, webhooks
from worker.records import JobRecords


@pytest.fixture(scope="module")
def records(redis_server) -> JobRecords:
    return JobRecords(redis_server.client(), "webhooktest")


# Any host, public addresses only, on the free ports the test sockets use: what an operator
# who wrote SELFSAMPLE_WEBHOOK_ALLOWED_HOSTS=* gets. Each form below reached 127.0.0.1 or
# 169.254.169.254 before the guard resolved hosts.
ANY_HOST = dict(webhook_allowed_hosts="*", webhook_allowed_networks="", webhook_allowed_ports="1024-65535")
LOOPBACK_FORMS = {
    "ip": "http://127.0.0.1:{port}/hook",
    "decimal": "http://2130706433:{port}/hook",
    "mapped": "http://[::ffff:127.0.0.1]:{port}/hook",
}


def _refused_and_nothing_connected(records, listener: Listener, url: str, **overrides) -> str:
    """Deliver to ``url``; the delivery must be refused before any try, and ``listener`` must
    have seen no connection. Returns the recorded reason."""
    job_id = ended_job(records, url.format(port=listener.port))
    status = webhooks.deliver(records, job_id, webhook_settings(**{**ANY_HOST, **overrides}))
    assert status["status"] == "refused" and status["attempts"] == [], status
    assert records.get(job_id).webhook["status"] == "refused"
    assert listener.connections() == 0, "a refused webhook reached the socket"
    return status["error"]


def test_loopback_address_is_refused_and_nothing_connects(records, listener):
    why = _refused_and_nothing_connected(records, listener, LOOPBACK_FORMS["ip"])
    assert "'127.0.0.1' is refused: it leads to a loopback address" in why
    assert "SELFSAMPLE_WEBHOOK_ALLOWED_NETWORKS" in why


def test_loopback_written_as_a_decimal_integer_is_refused_and_nothing_connects(records, listener):
    why = _refused_and_nothing_connected(records, listener, LOOPBACK_FORMS["decimal"])
    assert "'2130706433' is refused: it leads to a loopback address" in why


def test_ipv4_mapped_loopback_is_refused_and_nothing_connects(records, listener):
    why = _refused_and_nothing_connected(records, listener, LOOPBACK_FORMS["mapped"])
    assert "'::ffff:127.0.0.1' is refused: it leads to a loopback address" in why


def test_a_name_resolving_to_loopback_is_refused_and_nothing_connects(records, listener):
    why = _refused_and_nothing_connected(records, listener, "http://localhost:{port}/hook")
    assert "'localhost' is refused: it leads to a loopback address" in why


def test_a_port_not_allowed_is_refused_and_nothing_connects(records, listener):
    why = _refused_and_nothing_connected(
        records, listener, LOOPBACK_FORMS["ip"], webhook_allowed_networks="127.0.0.0/8", webhook_allowed_ports="80,443"
    )
    assert f"port {listener.port} is not one this server calls back (allowed: 80, 443;" in why


def test_cloud_metadata_address_is_refused_before_any_connection_is_tried(records):
    job_id = ended_job(records, "http://169.254.169.254/latest/meta-data/iam/security-credentials/")
    started = time.monotonic()
    status = webhooks.deliver(records, job_id, webhook_settings(**{**ANY_HOST, "webhook_allowed_ports": "80"}))
    assert status["status"] == "refused" and status["attempts"] == [], "refused before any try"
    assert "'169.254.169.254' is refused: it leads to a link-local address" in status["error"]
    assert time.monotonic() - started < 0.5, "no connection was waited for"


@pytest.mark.parametrize("form", sorted(LOOPBACK_FORMS))
def test_the_refused_forms_do_reach_the_socket_once_the_operator_allows_loopback(records, listener, form):
    """The control for the tests above: each form really points at the listening socket."""
    job_id = ended_job(records, LOOPBACK_FORMS[form].format(port=listener.port))
    allowed = webhook_settings(
        **{**ANY_HOST, "webhook_allowed_networks": "127.0.0.0/8"}, webhook_attempts=1, webhook_timeout=0.3
    )
    status = webhooks.deliver(records, job_id, allowed)
    assert status["status"] == "failed" and "no answer within" in status["attempts"][0]["error"]
    assert listener.connections() == 1


@pytest.mark.parametrize(
    ("address", "kind"),
    [
        ("10.1.2.3", "private"),
        ("100.64.0.1", "non-public"),
        ("0.0.0.0", "unspecified"),
        ("224.0.0.1", "multicast"),
        ("::1", "loopback"),
        ("fe80::1", "link-local"),
        ("::ffff:10.0.0.1", "private"),
        ("2002:a9fe:a9fe::1", "link-local address through"),  # 6to4 of 169.254.169.254
        ("64:ff9b::7f00:1", "loopback address through"),  # NAT64 of 127.0.0.1
        ("2001:0:4136:e378:8000:63bf:3fff:fdd2", "private"),  # Teredo
        ("8.8.8.8", None),
        ("::ffff:8.8.8.8", None),
        ("2002:808:808::1", None),  # 6to4 of a public address
        ("64:ff9b::808:808", None),  # NAT64 of a public address
        ("2606:4700::1111", None),
    ],
)
def test_addresses_are_judged_by_where_they_lead(address, kind):
    why = callback_urls.address_refusal(ipaddress.ip_address(address), [])
    assert (why is None) if kind is None else (kind in why), why


def test_allowed_networks_let_a_lan_station_through():
    lan = [ipaddress.ip_network("10.20.0.0/16")]
    assert callback_urls.address_refusal(ipaddress.ip_address("10.20.3.4"), lan) is None
    assert callback_urls.address_refusal(ipaddress.ip_address("::ffff:10.20.3.4"), lan) is None
    assert "private" in callback_urls.address_refusal(ipaddress.ip_address("10.21.0.1"), lan)
    assert (
        webhook_settings(webhook_allowed_networks="10.20.0.0/16, fd00::/8").to_env()[
            "SELFSAMPLE_WEBHOOK_ALLOWED_NETWORKS"
        ]
        == "10.20.0.0/16,fd00::/8"
    )
    with pytest.raises(ValidationError, match="WEBHOOK_ALLOWED_PORTS|webhook_allowed_ports|not a port"):
        webhook_settings(webhook_allowed_ports="80,99999")
