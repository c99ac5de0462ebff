"""Opening Zenoh sessions: peer mode, multicast scouting off, explicit endpoints.

The default is a mesh on loopback: every host listens on its own 127.0.0.1 port and
connects to the others' ports, so it works on one machine with nothing else running.
``connect`` to a router's endpoint (e.g. ``tcp/HOST:7447``) for a multi-host lab; a
``config_file`` (Zenoh's JSON5 config) adds user/password, access control and TLS.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import zenoh


def make_config(
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    config_file: str | None = None,
    mode: str = "peer",
) -> zenoh.Config:
    cfg = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return cfg


def open_session(listen: Sequence[str] = (), connect: Sequence[str] = (), config_file: str | None = None, mode: str = "peer") -> zenoh.Session:
    return zenoh.open(make_config(listen, connect, config_file, mode))
