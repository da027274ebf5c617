"""Which callback URLs a worker may call, and the address it then connects to.

A callback URL names a host; the guard is the address that name leads to,
not its spelling. ``check`` resolves the host once, refuses any address that
is not public (loopback, private, link-local, multicast, reserved,
unspecified, or an IPv6 form that leads to one of those: IPv4-mapped, 6to4,
NAT64, Teredo) unless the operator allowed its network
(``SELFSAMPLE_WEBHOOK_ALLOWED_NETWORKS``), refuses ports outside
``SELFSAMPLE_WEBHOOK_ALLOWED_PORTS``, and returns the checked address, which
the sender connects to without a second lookup (DNS rebinding). The API
calls ``refusal`` at submission (422 with the reason); the sender calls
``check`` again before every try, as settings and DNS can change.
"""

from __future__ import annotations

import ipaddress
import socket
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlsplit

from worker.settings import Settings


def _host(name: str) -> str:
    return name.strip().lower().rstrip(".").strip("[]")


def host_allowed(host: str, patterns: Iterable[str]) -> bool:
    """``host`` matches an allowed pattern: the same name (or IP literal), ``*.domain``
    for any name below ``domain`` (not ``domain`` itself), or ``*`` for any host."""
    host = _host(host)
    for pattern in map(_host, patterns):
        if pattern == "*" or pattern == host:
            return True
        if pattern.startswith("*.") and host.endswith(pattern[1:]):
            return True
    return False


IPAddress = ipaddress.IPv4Address | ipaddress.IPv6Address
Resolver = Callable[..., list[tuple[Any, ...]]]

NAT64_WELL_KNOWN = ipaddress.ip_network("64:ff9b::/96")
"""RFC 6052's prefix: routed to a NAT64 gateway, so judged only by the IPv4 address it embeds."""
NAT64 = (NAT64_WELL_KNOWN, ipaddress.ip_network("64:ff9b:1::/48"))
"""Prefixes whose last 32 bits are an IPv4 address a NAT64 gateway forwards to."""

EXTRA_NON_PUBLIC = (ipaddress.ip_network("192.0.0.0/24"),)
"""Not globally reachable (IANA), but public to the ``ipaddress`` of Python < 3.11.10 (RFC 7600's
192.0.0.8 and the like); its two anycast exceptions, 192.0.0.9 and .10, are not webhook receivers."""


class Refused(Exception):
    """This server will not call the URL (the message says why, for the job's owner)."""

    def __init__(self, reason: str, retryable: bool = False) -> None:
        super().__init__(reason)
        self.reason = reason
        self.retryable = retryable  # a failed lookup may work later; a forbidden address will not


@dataclass(frozen=True)
class Target:
    """A callback URL once checked: the address that was checked is the one connected to."""

    scheme: str
    host: str  # as in the URL, lower case: the Host header and, for https, the SNI / certificate name
    port: int
    address: str  # the checked IP address
    path: str  # path and query

    def url(self) -> str:
        literal = f"[{self.address}]" if ":" in self.address else self.address
        return f"{self.scheme}://{literal}:{self.port}{self.path}"

    def host_header(self) -> str:
        name = f"[{self.host}]" if ":" in self.host else self.host
        return name if self.port == DEFAULT_PORTS[self.scheme] else f"{name}:{self.port}"


DEFAULT_PORTS = {"http": 80, "https": 443}


def embedded_addresses(ip: IPAddress) -> list[IPAddress]:
    """The IPv4 addresses an IPv6 address leads to: 6to4 (2002::/16), NAT64 (64:ff9b::/96),
    Teredo (server and client)."""
    if ip.version == 4:
        return []
    assert isinstance(ip, ipaddress.IPv6Address)
    inner: list[IPAddress] = []
    if ip.sixtofour is not None:
        inner.append(ip.sixtofour)
    if any(ip in net for net in NAT64):
        inner.append(ipaddress.IPv4Address(int(ip) & 0xFFFFFFFF))
    if ip.teredo is not None:
        inner.extend(ip.teredo)
    return inner


def non_public(ip: IPAddress) -> str | None:
    """What kind of address this is when it is not one to call by default (None: public)."""
    kinds = (
        ("loopback", ip.is_loopback),
        ("unspecified", ip.is_unspecified),
        ("link-local", ip.is_link_local),
        ("multicast", ip.is_multicast),
        ("private", ip.is_private),
        ("reserved", ip.is_reserved),
        ("non-public", not ip.is_global or any(ip in net for net in EXTRA_NON_PUBLIC)),  # e.g. 100.64.0.0/10
    )
    return next((kind for kind, flag in kinds if flag), None)


def address_refusal(ip: IPAddress, networks: Sequence[ipaddress.IPv4Network | ipaddress.IPv6Network]) -> str | None:
    """Why a webhook may not go to ``ip`` (None: it may). An IPv4-mapped IPv6 address is the
    IPv4 address to the kernel, so it is judged as that; an address that embeds another
    (6to4, NAT64, Teredo) passes only if both do. A non-public address passes only inside
    one of ``networks`` (SELFSAMPLE_WEBHOOK_ALLOWED_NETWORKS)."""
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    for candidate in [ip, *embedded_addresses(ip)]:
        if any(candidate.version == net.version and candidate in net for net in networks):
            continue
        if candidate == ip and ip in NAT64_WELL_KNOWN:
            continue  # ::/8 makes it "reserved" to ipaddress; what counts is where the gateway goes
        kind = non_public(candidate)
        if kind is not None:
            via = "" if candidate == ip else " through the address it embeds"
            article = "an" if kind[0] in "aeiou" else "a"
            return (
                f"it leads to {article} {kind} address{via}, which this server does not call "
                "(the operator may allow such networks in SELFSAMPLE_WEBHOOK_ALLOWED_NETWORKS)"
            )
    return None


def check(url: str, settings: Settings, resolve: Resolver | None = None) -> Target:
    """Check ``url`` against the settings and resolve its host, once: raises :class:`Refused`,
    or returns the address to connect to. Every address the host resolves to must pass
    (a name that also resolves to an inside address is refused), and the first one is used,
    so nothing is looked up again between this check and the connection (DNS rebinding)."""
    if not settings.webhook_allowed_hosts:
        raise Refused(
            "this server sends no webhooks (its SELFSAMPLE_WEBHOOK_ALLOWED_HOSTS is empty); "
            "submit without callback_url, or ask the operator to allow your host"
        )
    parts = urlsplit(url)
    scheme = parts.scheme.lower()
    if scheme not in DEFAULT_PORTS:
        raise Refused("callback_url must be an http:// or https:// URL")
    host = _host(parts.hostname or "")
    if not host:
        raise Refused("callback_url names no host")
    if not host_allowed(host, settings.webhook_allowed_hosts):
        raise Refused(
            f"host {host!r} is not one this server may call back "
            "(ask the operator to add it to SELFSAMPLE_WEBHOOK_ALLOWED_HOSTS)"
        )
    try:
        port = DEFAULT_PORTS[scheme] if parts.port is None else parts.port  # :0 is refused, not port 80
    except ValueError:
        raise Refused("callback_url has an invalid port") from None
    if not settings.webhook_port_allowed(port):
        raise Refused(
            f"port {port} is not one this server calls back "
            f"(allowed: {', '.join(settings.webhook_allowed_ports) or 'none'}; SELFSAMPLE_WEBHOOK_ALLOWED_PORTS)"
        )
    try:
        found = (resolve or socket.getaddrinfo)(host, port, type=socket.SOCK_STREAM, proto=socket.IPPROTO_TCP)
        addresses = [ipaddress.ip_address(str(info[4][0]).split("%", 1)[0]) for info in found]
    except (OSError, UnicodeError, ValueError):
        raise Refused(f"host {host!r} could not be resolved", retryable=True) from None
    if not addresses:
        raise Refused(f"host {host!r} could not be resolved", retryable=True)
    for ip in addresses:
        why = address_refusal(ip, settings.webhook_allowed_networks)
        if why is not None:
            raise Refused(f"callback_url host {host!r} is refused: {why}")
    path = (parts.path or "/") + (f"?{parts.query}" if parts.query else "")
    return Target(scheme=scheme, host=host, port=port, address=str(addresses[0]), path=path)


def refusal(url: str, settings: Settings) -> str | None:
    """Why this server will not call ``url`` back (None: it will). The API refuses such a
    submission with this reason; the sender checks again before every try, as settings and
    DNS can change."""
    try:
        check(url, settings)
    except Refused as exc:
        return exc.reason
    return None
