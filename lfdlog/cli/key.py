"""``lfdlog key``: a recording host's ed25519 key (``lfdlog.signing``).

``lfdlog key new PATH`` makes the private key file (mode 0600, never over a file) and
``PATH.pub``; ``lfdlog key show PATH`` prints a key file's public key (what
``lfdlog verify --key`` takes).
"""

from __future__ import annotations

import argparse

from .options import DEFAULT_KEY, KEY_ENV


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("key", help="a recording host's signing key: new, show")
    verbs = p.add_subparsers(dest="verb", required=True)
    new = verbs.add_parser("new", help=f"make a new host key file (mode 0600) and PATH.pub; the default key is ${KEY_ENV} or {DEFAULT_KEY}")
    new.add_argument("path", nargs="?", default=None, help=f"key file to make (default ${KEY_ENV}, else {DEFAULT_KEY})")
    new.set_defaults(func=run_new)
    show = verbs.add_parser("show", help="print the public key of a key file (or a .pub file)")
    show.add_argument("path")
    show.set_defaults(func=run_show)


def run_new(args: argparse.Namespace) -> int:
    import os
    from pathlib import Path

    from ..signing import new_key_file, public_path

    path = Path(args.path or os.environ.get(KEY_ENV) or DEFAULT_KEY.expanduser())
    key = new_key_file(path)
    print(f"wrote {path} (private, mode 0600) and {public_path(path)}")
    print(f"public key: {key.public_key}")
    return 0


def run_show(args: argparse.Namespace) -> int:
    from ..signing import public_key_from

    print(public_key_from(args.path))
    return 0
