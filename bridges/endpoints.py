"""Zenoh endpoints and bind addresses read as text: which host an endpoint names, and
whether a host is this machine only. No zenoh here, so the up-front checks of a command
(``bridges.checks``) and the TLS set-up (``bridges.tls``) need not load it, and
``bridges.net`` (which opens sessions with TLS) and ``bridges.tls`` no longer import
each other."""

from __future__ import annotations

import ipaddress


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address or name to bind or reach) is this machine only:
    ``localhost``, 127.0.0.0/8, ``::1`` and an IPv4-mapped loopback; any other name, an
    unspecified address (0.0.0.0, ::) and anything unparsable are not."""
    name = host.strip().strip("[]").rstrip(".").lower()
    if name == "localhost":
        return True
    try:
        ip = ipaddress.ip_address(name)
    except ValueError:
        return False
    mapped = getattr(ip, "ipv4_mapped", None)
    return ip.is_loopback or (mapped is not None and mapped.is_loopback)


def endpoint_host(endpoint: str) -> str:
    """The host of a Zenoh endpoint ``proto/host:port`` (``ValueError`` when it is none)."""
    proto, sep, rest = endpoint.partition("/")
    host, colon, port = rest.rpartition(":")
    if not sep or not colon or not proto or not host or not port.isdigit():
        raise ValueError(f"{endpoint!r} is no Zenoh endpoint (proto/host:port, e.g. tcp/127.0.0.1:7447)")
    return host
