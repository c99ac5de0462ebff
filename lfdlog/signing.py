"""Host keys and signatures over a session's chain head (ed25519, the ``cryptography`` package).

Each recording host has one ed25519 key. ``new_key_file(path)`` makes it: the private
key as unencrypted PKCS#8 PEM in ``path`` (mode 0600, never over an existing file) and
the public key as 64 hex digits in ``path.pub``. ``load_key_file`` refuses a private key
file that others may read (as ssh does).

What is signed (``head_message``): the bytes ``b"lfdlog chain head v1\\n"`` followed by
``"<session_id>\\n<seq>\\n<hash>"`` in ASCII, where ``seq`` and ``hash`` are those of the
chain head, the last event before the ``ChainSigned`` event that holds the signature.
The hash chain makes that one signature cover every event up to ``seq``, byte for byte.
A verifier in another language rebuilds the message from the stored ``ChainSigned``
fields and checks it with any ed25519 library (RFC 8032).

This module knows no files but key files, and no events: ``lfdlog.store`` seals and checks.
"""

from __future__ import annotations

import os
import re
import stat
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from .errors import InvalidInputError
from .inputs import MAX_KEY_BYTES, read_bounded
from .output import staged_new_files, write_private

ALGORITHM = "ed25519"
CONTEXT = b"lfdlog chain head v1\n"
_HEX64 = re.compile(r"[0-9a-f]{64}")
_HEX128 = re.compile(r"[0-9a-f]{128}")


def head_message(session_id: str, seq: int, head_hash: str) -> bytes:
    """The bytes a ``ChainSigned`` event's signature covers (see the module docstring)."""
    return CONTEXT + f"{session_id}\n{seq}\n{head_hash}".encode("ascii")


class HostKey:
    """A recording host's private key: ``sign(message) -> hex``; ``public_key`` in hex."""

    def __init__(self, private: Ed25519PrivateKey) -> None:
        self._private = private
        self.public_key = private.public_key().public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw).hex()

    @classmethod
    def generate(cls) -> HostKey:
        return cls(Ed25519PrivateKey.generate())

    def sign(self, message: bytes) -> str:
        """The ed25519 signature of ``message``, 128 hex digits."""
        return self._private.sign(message).hex()

    def private_pem(self) -> bytes:
        return self._private.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        )


def new_key_file(path: str | Path) -> HostKey:
    """Make a new host key in ``path`` (mode 0600) and its public key in ``path.pub``;
    refuses if either exists (a key is never replaced: its sessions name it). Both are
    written to temporary names and linked together (``staged_new_files``): a full disk
    leaves neither, so the same command succeeds once there is room."""
    target = Path(path)
    if not str(path).strip():
        raise InvalidInputError("the key file: an empty path (an unset variable?): name the key file")
    pub = public_path(target)
    for p in (target, pub):
        if p.exists() or p.is_symlink():
            raise InvalidInputError(f"{p} already exists: a host key is never overwritten (its sessions are signed by it)")
    target.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    key = HostKey.generate()
    with staged_new_files([target, pub]) as (tmp, tmp_pub):
        write_private(tmp, key.private_pem(), 0o600)
        write_private(tmp_pub, (key.public_key + "\n").encode(), 0o644)
    return key


def public_path(path: str | Path) -> Path:
    """Where the public key of the key file ``path`` is written: ``path.pub``."""
    p = Path(path)
    return p.with_name(p.name + ".pub")


def load_key_file(path: str | Path) -> HostKey:
    """The host key in ``path``; ``InvalidInputError`` if it is missing, readable by
    others (group or world), or not an ed25519 private key."""
    if not str(path).strip():
        raise InvalidInputError("the key file name is empty (an unset variable?): give a key file")
    p = Path(path)
    try:
        mode = p.stat().st_mode
    except FileNotFoundError:
        raise InvalidInputError(f"{p}: no such key file (make one with: lfdlog key new {p})") from None
    except OSError as exc:
        raise InvalidInputError(f"{p}: cannot read it as a key file ({exc.strerror or exc})") from None
    data = read_bounded(p, MAX_KEY_BYTES, "key file")  # /dev/zero or a FIFO: a sentence, not a hang
    if b"-----BEGIN" not in data[:4096] or b"PRIVATE KEY-----" not in data[:4096]:
        # said before the permission check: chmod advice for a file that is no key misleads
        raise InvalidInputError(f"{p}: not a PEM private key file (make one with: lfdlog key new FILE)")
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise InvalidInputError(f"{p}: a private key must be readable by its owner only (chmod 600 {p})")
    try:
        private = serialization.load_pem_private_key(data, password=None)
    except (ValueError, TypeError) as exc:
        raise InvalidInputError(f"{p}: not an unencrypted PEM private key ({exc})") from None
    if not isinstance(private, Ed25519PrivateKey):
        raise InvalidInputError(f"{p}: not an ed25519 key ({type(private).__name__})")
    return HostKey(private)


def public_key_from(text: str) -> str:
    """A public key in hex from ``text``: 64 hex digits, or a file holding them (a
    ``.pub`` file from ``new_key_file``), or a PEM public or private key file."""
    value = text.strip().lower()
    if not value:
        # '' from an unset variable must never mean "no key": that turns the check off
        raise InvalidInputError("--key is empty (an unset variable?): give 64 hex digits or a key file")
    if _HEX64.fullmatch(value):
        return value
    p = Path(text)
    if not text:
        raise InvalidInputError("--key: empty (an unset variable?): give 64 hex digits or a key file")
    if not p.exists():
        raise InvalidInputError(f"--key: {text!r} is neither 64 hex digits nor a key file")
    data = read_bounded(p, MAX_KEY_BYTES, "key file")
    first = data.strip().decode("ascii", "replace").lower()
    if _HEX64.fullmatch(first):
        return first
    if first and re.fullmatch(r"[0-9a-f]+", first):  # a .pub file cut short (or padded): said as such
        raise InvalidInputError(f"{p}: holds {len(first)} hex digits, a public key has 64: the key file is truncated or damaged")
    if b"PUBLIC KEY-----" in data[:4096]:
        try:
            loaded = serialization.load_pem_public_key(data)
        except ValueError:
            raise InvalidInputError(f"{p}: a PEM public key that does not load (truncated or damaged?)") from None
    else:
        loaded = load_key_file(p)._private.public_key()
    if not isinstance(loaded, Ed25519PublicKey):
        raise InvalidInputError(f"{p}: not an ed25519 public key")
    return loaded.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw).hex()


def public_keys_from(texts: list[str] | None) -> list[str]:
    """The accepted public keys (hex, in the order given, each once) of repeated ``--key``
    values; None or [] gives []. An empty value is refused (see ``public_key_from``)."""
    out: list[str] = []
    for text in texts or []:
        key = public_key_from(text)
        if key not in out:
            out.append(key)
    return out


def check_signature(public_key: str, message: bytes, signature: str) -> bool:
    """Whether ``signature`` (hex) is ``public_key``'s (hex) ed25519 signature of ``message``."""
    if not (isinstance(public_key, str) and _HEX64.fullmatch(public_key)):
        return False
    if not (isinstance(signature, str) and _HEX128.fullmatch(signature)):
        return False
    try:
        Ed25519PublicKey.from_public_bytes(bytes.fromhex(public_key)).verify(bytes.fromhex(signature), message)
    except InvalidSignature:
        return False
    return True
