"""TLS for the lab network: a lab CA, host certificates, and Zenoh's TLS settings.

``lfdlog tls init DIR`` makes ``DIR/ca.pem`` (a self-signed lab CA; its key
``DIR/ca.key`` signs the hosts' certificates and should then be kept off the hosts) and
for each host ``DIR/<host>.pem`` + ``DIR/<host>.key`` (ECDSA P-256, valid for the given
IP addresses and DNS names, for server and client authentication). Every host then
runs with ``--tls DIR`` (``lfdlog live --tls DIR`` passes it to all of them): its Zenoh
links are ``tls/...`` endpoints with mutual authentication (``enable_mtls``), so a peer
without a certificate signed by the lab CA cannot connect.

Copy to each machine only ``ca.pem`` and that host's two files. Keys are written with
mode 0600; nothing existing is overwritten.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import json
import os
import re
from collections.abc import Sequence
from pathlib import Path

from lfdlog.errors import InvalidInputError
from lfdlog.output import check_folder_path, make_folder

HOST_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")
DEFAULT_HOSTS = ("service", "robot", "ar", "joystick", "headset", "router")
VALID_DAYS = 365


class TlsFiles:
    """The TLS files of one host in a lab folder: ``ca.pem``, ``<host>.pem``, ``<host>.key``."""

    def __init__(self, folder: str | Path, host: str) -> None:
        if not HOST_NAME.fullmatch(host):
            raise InvalidInputError(f"host names are 1-64 characters of A-Z a-z 0-9 _ -, got {host!r}")
        self.folder, self.host = Path(folder), host
        self.ca, self.cert, self.key = self.folder / "ca.pem", self.folder / f"{host}.pem", self.folder / f"{host}.key"

    def check(self) -> TlsFiles:
        missing = [str(p) for p in (self.ca, self.cert, self.key) if not p.is_file()]
        if missing:
            raise InvalidInputError(f"TLS files missing: {', '.join(missing)} (make them with `lfdlog tls init {self.folder}`)")
        return self

    def zenoh_settings(self) -> dict[str, object]:
        """``transport/link/tls/*`` for Zenoh: this host's certificate for listening and
        connecting, the lab CA as the only root, mutual authentication."""
        cert, key, ca = (str(p.resolve()) for p in (self.cert, self.key, self.ca))
        return {
            "root_ca_certificate": ca,
            "listen_certificate": cert,
            "listen_private_key": key,
            "connect_certificate": cert,
            "connect_private_key": key,
            "enable_mtls": True,
            "verify_name_on_connect": True,
        }

    def ssl_server_context(self):
        """An ``ssl.SSLContext`` serving this host's certificate (the headset page: https/wss)."""
        import ssl

        ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        ctx.minimum_version = ssl.TLSVersion.TLSv1_2
        ctx.load_cert_chain(self.cert, self.key)
        return ctx


def apply_to_config(cfg, files: TlsFiles) -> None:
    """Put ``files``' TLS settings into a ``zenoh.Config``."""
    for key, value in files.zenoh_settings().items():
        cfg.insert_json5(f"transport/link/tls/{key}", json.dumps(value))


# ---------------------------------------------------------------------- making them


def _write_new(path: Path, data: bytes, private: bool) -> None:
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL
    fd = os.open(path, flags, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)


def make_lab(folder: str | Path, hosts: Sequence[str] = DEFAULT_HOSTS, ips: Sequence[str] = ("127.0.0.1",), dns: Sequence[str] = ("localhost",), days: int = VALID_DAYS, ca_name: str = "lfdlog lab CA") -> list[Path]:
    """A lab CA and one certificate per host in ``folder`` (created; existing files are
    refused, nothing is overwritten). Returns the files written."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    folder = check_folder_path(folder, "the TLS folder")
    if not 1 <= days <= 3650:
        raise InvalidInputError(f"certificates are valid for 1-3650 days, got {days}")
    files = [TlsFiles(folder, h) for h in hosts]
    try:
        addresses = [ipaddress.ip_address(ip) for ip in ips]
    except ValueError as exc:
        raise InvalidInputError(f"not an IP address: {exc}") from None
    targets = [folder / "ca.pem", folder / "ca.key"] + [p for f in files for p in (f.cert, f.key)]
    existing = [str(p) for p in targets if p.exists()]
    if existing:
        raise InvalidInputError(f"{', '.join(existing)} exist: lfdlog never overwrites a file, choose a new folder")
    make_folder(folder, "the TLS folder")
    now = dt.datetime.now(dt.timezone.utc) - dt.timedelta(minutes=5)
    pem = lambda key: key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())  # noqa: E731

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, ca_name)])
    ca = (
        x509.CertificateBuilder().subject_name(ca_subject).issuer_name(ca_subject).public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number()).not_valid_before(now).not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False, data_encipherment=False,
                                     key_agreement=False, key_cert_sign=True, crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    _write_new(folder / "ca.pem", ca.public_bytes(serialization.Encoding.PEM), private=False)
    _write_new(folder / "ca.key", pem(ca_key), private=True)
    written = [folder / "ca.pem", folder / "ca.key"]
    san = x509.SubjectAlternativeName([x509.DNSName(d) for d in dns] + [x509.IPAddress(a) for a in addresses])
    for f in files:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder().subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f.host)])).issuer_name(ca_subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now).not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(san, critical=False)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256())
        )
        _write_new(f.cert, cert.public_bytes(serialization.Encoding.PEM), private=False)
        _write_new(f.key, pem(key), private=True)
        written += [f.cert, f.key]
    return written


def register(sub: argparse._SubParsersAction) -> None:
    """``lfdlog tls init DIR``: a lab CA and host certificates (entry point ``lfdlog.commands``)."""
    p = sub.add_parser("tls", help="TLS for the lab network: make a lab CA and host certificates")
    tsub = p.add_subparsers(dest="tls_command", required=True)
    init = tsub.add_parser("init", help="a lab CA and a certificate per host in a new folder")
    init.add_argument("folder")
    init.add_argument("--hosts", default=",".join(DEFAULT_HOSTS), help=f"comma-separated host names (default {','.join(DEFAULT_HOSTS)})")
    init.add_argument("--ip", action="append", default=None, help="an IP address the hosts are reached at (repeatable; default 127.0.0.1)")
    init.add_argument("--dns", action="append", default=None, help="a DNS name the hosts are reached at (repeatable; default localhost)")
    init.add_argument("--days", type=int, default=VALID_DAYS)
    init.set_defaults(func=_cmd_init)


def _cmd_init(args: argparse.Namespace) -> int:
    hosts = [h.strip() for h in args.hosts.split(",") if h.strip()]
    written = make_lab(args.folder, hosts, args.ip or ["127.0.0.1"], args.dns or ["localhost"], args.days)
    for p in written:
        print(p)
    print(f"copy ca.pem and <host>.pem/.key to each host; keep {Path(args.folder) / 'ca.key'} off them")
    return 0
