"""Opening Zenoh sessions: peer mode, multicast scouting off, explicit endpoints.

The default is a mesh on loopback: every host listens on its own 127.0.0.1 port and
connects to the others' ports, so it works on one machine with nothing else running.
``connect`` to a router's endpoint (e.g. ``tcp/HOST:7447``) for a multi-host lab; a
``config_file`` (Zenoh's JSON5 config) adds user/password and access control; ``tls``
(``bridges.tls.TlsFiles``) this host's certificate, the lab CA and mutual TLS for
``tls/...`` endpoints.
"""

from __future__ import annotations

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

