"""Opening Zenoh sessions: peer mode, multicast scouting off, explicit endpoints.

The default is a mesh on loopback: every host listens on its own 127.0.0.1 port and
connects to the others' ports, so it works on one machine with nothing else running.
``connect`` to a router's endpoint (e.g. ``tcp/HOST:7447``) for a multi-host lab; a
``config_file`` (Zenoh's JSON5 config) adds user/password and access control; ``tls``
(``bridges.tls.TlsFiles``) this host's certificate, the lab CA and mutual TLS for
``tls/...`` endpoints.
"""

from __future__ import annotations

import ipaddress
import json
from collections.abc import Sequence
from typing import TYPE_CHECKING

import zenoh

if TYPE_CHECKING:
    from .tls import TlsFiles


def make_config(
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    config_file: str | None = None,
    mode: str = "peer",
    tls: TlsFiles | None = None,
) -> zenoh.Config:
    if config_file:
        from lfdlog.inputs import MAX_SETTINGS_BYTES, read_text_bounded

        cfg = zenoh.Config.from_json5(read_text_bounded(config_file, MAX_SETTINGS_BYTES, "Zenoh config file"))
    else:
        cfg = zenoh.Config()
    if tls is not None:
        from .tls import apply_to_config

        apply_to_config(cfg, tls.check())
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return cfg


def open_session(listen: Sequence[str] = (), connect: Sequence[str] = (), config_file: str | None = None, mode: str = "peer", tls: TlsFiles | None = None) -> zenoh.Session:
    return zenoh.open(make_config(listen, connect, config_file, mode, tls))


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

