"""TLS for the lab network: a lab CA, host certificates, and Zenoh's TLS settings.

``lfdlog tls init DIR`` makes ``DIR/ca.pem`` (a self-signed lab CA; its key
``DIR/ca.key`` signs the hosts' certificates and should then be kept off the hosts) and
for each host ``DIR/<host>.pem`` + ``DIR/<host>.key`` (ECDSA P-256, valid for the given
IP addresses and DNS names, for server and client authentication). Every host then
runs with ``--tls DIR`` (``lfdlog live --tls DIR`` passes it to all of them): its Zenoh
links are ``tls/...`` endpoints with mutual authentication (``enable_mtls``), so a peer
without a certificate signed by the lab CA cannot connect.

Copy to each machine only ``ca.pem`` and that host's two files. Keys are written with
mode 0600; nothing existing is overwritten, and ``DIR`` must be new or empty (a lab's
keys live in a folder of their own, not among other files).

Each host checks its own files at start (``TlsFiles.check(serve=..., connect=...,
names=...)``) and refuses with a sentence naming the file and the reason: a CA that is
no CA or is out of its dates; a certificate out of its dates, not issued by the CA it
is given, without the key usage its role needs (server authentication to listen or
serve the page, client authentication to connect), without the names it is reached at,
or whose key is not its key. A host that cannot link to the peers it connects to within
a deadline says why (``wait_for_peers``): a TLS handshake of its own (``probe``) names
the peer's address and what the peer or this host refused. Zenoh logs a refused
handshake on the accepting side (``zenoh_link_tls``, at warning level: the alert, not
the peer's address: Zenoh does not expose it there).
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import json
import re
from collections.abc import Sequence
from pathlib import Path

from lfdlog.errors import InvalidInputError, LfdlogError
from lfdlog.output import check_folder_path, is_partial_of, make_folder, staged_new_files, write_private

HOST_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")
DNS_NAME = re.compile(r"(?=.{1,253}$)([A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*\.?")
DEFAULT_HOSTS = ("service", "robot", "ar", "joystick", "headset", "router")
VALID_DAYS = 365


class TlsFiles:
    """The TLS files of one host in a lab folder: ``ca.pem``, ``<host>.pem``, ``<host>.key``."""

    def __init__(self, folder: str | Path, host: str) -> None:
        if not HOST_NAME.fullmatch(host):
            raise InvalidInputError(f"host names are 1-64 characters of A-Z a-z 0-9 _ -, got {host!r}")
        self.folder, self.host = Path(folder), host
        self.ca, self.cert, self.key = self.folder / "ca.pem", self.folder / f"{host}.pem", self.folder / f"{host}.key"

    def check(self, *, serve: bool = False, connect: bool = False, names: Sequence[str] = (), now: dt.datetime | None = None) -> TlsFiles:
        """These files exist and are usable for a host that listens or serves (``serve``:
        server authentication, and ``names`` in its certificate) and connects
        (``connect``: client authentication); ``InvalidInputError`` names the file and why."""
        missing = [str(p) for p in (self.ca, self.cert, self.key) if not p.is_file()]
        if missing:
            raise InvalidInputError(f"TLS files missing: {', '.join(missing)} (make them with `lfdlog tls init {self.folder}`)")
        check_certificate(self, serve=serve, connect=connect, names=names, now=now)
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


def check_host_files(folder: str | Path, host: str, *, listen: Sequence[str], connect: bool, page_host: str | None = None) -> TlsFiles:
    """``host``'s files in ``folder``, checked for what it does: it serves at the ``tls/``
    endpoints of ``listen`` (their addresses in its certificate) and, ``page_host``, the
    headset page; ``connect``: it dials peers. A host makes this check at start
    (``roles._open``), and ``lfdlog live`` for every host before any starts."""
    from .endpoints import endpoint_host

    names = [endpoint_host(e) for e in listen if e.startswith("tls/")]
    return TlsFiles(folder, host).check(serve=bool(names) or bool(page_host), connect=connect,
                                        names=names + ([page_host] if page_host else []))


def _load_cert(path: Path, what: str):
    from cryptography import x509

    try:
        return x509.load_pem_x509_certificate(path.read_bytes())
    except (OSError, ValueError) as exc:
        raise InvalidInputError(f"{path}: not a PEM certificate ({what}): {exc}") from None


def _dates(cert, path: Path, what: str, now: dt.datetime) -> None:
    start, end = cert.not_valid_before_utc, cert.not_valid_after_utc
    if now < start:
        raise InvalidInputError(f"{path}: the {what} is not valid yet: valid from {start:%Y-%m-%d %H:%M} UTC (now {now:%Y-%m-%d %H:%M} UTC; "
                                "is this machine's clock right?)")
    if now > end:
        raise InvalidInputError(f"{path}: the {what} expired on {end:%Y-%m-%d %H:%M} UTC (make new ones with `lfdlog tls init`)")


def _names(cert) -> tuple[list[str], list[str]]:
    from cryptography import x509

    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return [], []
    return [d.lower() for d in san.get_values_for_type(x509.DNSName)], [str(a) for a in san.get_values_for_type(x509.IPAddress)]


def check_certificate(files: TlsFiles, *, serve: bool, connect: bool, names: Sequence[str] = (), now: dt.datetime | None = None) -> None:
    """``InvalidInputError`` naming the file and the reason when ``files`` cannot work
    for this host's role (see ``TlsFiles.check``)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization
    from cryptography.x509.oid import ExtendedKeyUsageOID

    now = now or dt.datetime.now(dt.timezone.utc)
    ca = _load_cert(files.ca, "the lab CA")
    try:
        is_ca = ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    except x509.ExtensionNotFound:
        is_ca = False
    if not is_ca:
        raise InvalidInputError(f"{files.ca}: not a CA certificate (no CA basic constraint): give the lab CA as ca.pem")
    _dates(ca, files.ca, "lab CA certificate", now)
    cert = _load_cert(files.cert, f"{files.host}'s certificate")
    _dates(cert, files.cert, f"{files.host} certificate", now)
    try:
        cert.verify_directly_issued_by(ca)
    except Exception as exc:  # noqa: BLE001 - InvalidSignature, or a CA of another key type or name
        raise InvalidInputError(f"{files.cert}: not issued by the lab CA in {files.ca} (issuer {cert.issuer.rfc4514_string()!r}, "
                                f"the CA is {ca.subject.rfc4514_string()!r}; {type(exc).__name__}): peers would refuse it") from None
    try:
        usage = cert.extensions.get_extension_for_class(x509.KeyUsage).value
        if not usage.digital_signature:
            raise InvalidInputError(f"{files.cert}: its key usage does not allow digital signatures (a TLS handshake needs them)")
    except x509.ExtensionNotFound:
        pass
    try:
        eku = set(cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value)
    except x509.ExtensionNotFound:
        eku = None  # no restriction
    for needed, role, why in ((serve, ExtendedKeyUsageOID.SERVER_AUTH, "server authentication (it listens or serves the page)"),
                              (connect, ExtendedKeyUsageOID.CLIENT_AUTH, "client authentication (it connects to its peers)")):
        if needed and eku is not None and role not in eku:
            raise InvalidInputError(f"{files.cert}: the {files.host} certificate is not for {why}: its extended key usage is "
                                    f"{sorted(o._name for o in eku)}")
    if serve:
        dns, ips = _names(cert)
        for name in names:
            try:
                ok = str(ipaddress.ip_address(name.strip("[]"))) in ips
            except ValueError:
                ok = name.lower().rstrip(".") in dns
            if not ok and name not in ("0.0.0.0", "::", "[::]"):
                raise InvalidInputError(f"{files.cert}: the {files.host} certificate does not carry the name {name!r} it is reached at "
                                        f"(its names: {', '.join(dns + ips) or 'none'}): peers verifying the name would refuse it")
    try:
        key = serialization.load_pem_private_key(files.key.read_bytes(), password=None)
    except (OSError, ValueError, TypeError) as exc:
        raise InvalidInputError(f"{files.key}: not an unencrypted PEM private key ({exc})") from None
    pub = serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo
    if key.public_key().public_bytes(*pub) != cert.public_key().public_bytes(*pub):
        raise InvalidInputError(f"{files.key}: not the key of {files.cert} (they do not match)")


def probe(endpoint: str, files: TlsFiles, timeout_s: float = 5.0) -> str:
    """A TLS handshake of this host's own with the peer at ``endpoint`` (``tls/host:port``):
    a sentence saying what happened (who refused what), naming the peer's address."""
    import socket
    import ssl

    proto, _, rest = endpoint.partition("/")
    host, _, port = rest.rpartition(":")
    host = host.strip("[]")
    if proto != "tls" or not port.isdigit():
        return f"{endpoint}: not a tls/ endpoint"
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    ctx.load_verify_locations(files.ca)
    ctx.load_cert_chain(files.cert, files.key)
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s) as raw, ctx.wrap_socket(raw, server_hostname=host) as tls:
            tls.settimeout(min(1.0, timeout_s))
            try:  # TLS 1.3: the peer refuses our certificate after the handshake, on the first read
                tls.recv(1)
            except (TimeoutError, socket.timeout):
                pass  # the peer waits for us to speak: it took our certificate
            return f"the TLS handshake with {host}:{port} succeeds (both certificates accepted): the link failed for another reason"
    except ssl.SSLCertVerificationError as exc:
        return f"this host refuses the certificate of the peer at {host}:{port}: {exc.verify_message}"
    except ssl.SSLError as exc:
        reason = exc.reason or str(exc)
        return f"the peer at {host}:{port} refused this host's certificate {files.cert} ({str(reason).lower().replace('_', ' ')})"
    except OSError as exc:
        return f"no TLS peer answers at {host}:{port} ({exc.strerror or exc})"


class LinkError(LfdlogError):
    """A host could not link to its peers within its deadline (the sentence says why)."""


def wait_for_peers(zs, connect: Sequence[str], files: TlsFiles | None, timeout_s: float, role: str) -> None:
    """Return once ``zs`` has a peer for each endpoint in ``connect``; else, after
    ``timeout_s``, ``LinkError`` naming the endpoints and (TLS) why each was refused."""
    import time

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if len(list(zs.info.peers_zid())) + len(list(zs.info.routers_zid())) >= len(connect):
            return
        time.sleep(0.1)
    if files is not None:
        reasons = [probe(e, files) for e in connect if e.startswith("tls/")]
        why = "; ".join(reasons) or "no tls/ endpoint to probe"
    else:
        why = "nothing answered, or the peer refused the link"
    raise LinkError(f"the {role} host could not link to {', '.join(connect)} within {timeout_s:g} s: {why}")


def apply_to_config(cfg, files: TlsFiles) -> None:
    """Put ``files``' TLS settings into a ``zenoh.Config``."""
    for key, value in files.zenoh_settings().items():
        cfg.insert_json5(f"transport/link/tls/{key}", json.dumps(value))


# ---------------------------------------------------------------------- making them


def make_lab(folder: str | Path, hosts: Sequence[str] = DEFAULT_HOSTS, ips: Sequence[str] = ("127.0.0.1",), dns: Sequence[str] = ("localhost",), days: int = VALID_DAYS, ca_name: str = "lfdlog lab CA") -> list[Path]:
    """A lab CA and one certificate per host in ``folder`` (created, or an empty folder;
    one that holds files is refused, nothing is overwritten). Returns the files written."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    folder = check_folder_path(folder, "the TLS folder")
    if not 1 <= days <= 3650:
        raise InvalidInputError(f"certificates are valid for 1-3650 days, got {days}")
    # Certificates that could not work are refused before anything is written.
    if not hosts:
        raise InvalidInputError("no host names (--hosts ''?): name the hosts to make certificates for, e.g. service,robot")
    if len(set(hosts)) != len(hosts):
        raise InvalidInputError(f"a host name is given twice: {', '.join(hosts)}")
    if any(not d.strip() for d in dns) or any(not ip.strip() for ip in ips):
        raise InvalidInputError("an empty DNS name or IP address (--dns '' or --ip ''?): give the names the hosts are reached at")
    for d in dns:
        if not DNS_NAME.fullmatch(d):
            raise InvalidInputError(f"{d!r} is not a DNS name (letters, digits and '-' in dot-separated labels of 1-63)")
    if not dns and not ips:
        raise InvalidInputError("certificates need a DNS name or an IP address the hosts are reached at")
    files = [TlsFiles(folder, h) for h in hosts]
    try:
        addresses = [ipaddress.ip_address(ip) for ip in ips]
    except ValueError as exc:
        raise InvalidInputError(f"not an IP address: {exc}") from None
    targets = [folder / "ca.pem", folder / "ca.key"] + [p for f in files for p in (f.cert, f.key)]
    existing = [str(p) for p in targets if p.exists()]
    if existing:
        raise InvalidInputError(f"{', '.join(existing)} exist: lfdlog never overwrites a file, choose a new folder")
    # A lab is a folder of its own: its keys are kept apart from other files (and a killed
    # run's temporary files of these names are its own, not another's).
    others = [] if not folder.is_dir() else sorted(p.name for p in folder.iterdir() if not any(is_partial_of(p.name, t.name) for t in targets))
    if others:
        shown = ", ".join(others[:4]) + (f" and {len(others) - 4} more" if len(others) > 4 else "")
        raise InvalidInputError(f"the TLS folder {folder} is not empty (it holds {shown}): tls init makes a lab CA and its host "
                                "certificates in a new or empty folder of their own, and never writes among other files or "
                                "overwrites one; choose a new folder")
    made = not folder.exists()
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
    # Every file is written to a temporary name and all are linked at the end: a full
    # disk leaves none of them, and the same command succeeds once there is room.
    contents: list[tuple[bytes, int]] = [(ca.public_bytes(serialization.Encoding.PEM), 0o644), (pem(ca_key), 0o600)]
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
        contents += [(cert.public_bytes(serialization.Encoding.PEM), 0o644), (pem(key), 0o600)]
    try:
        with staged_new_files(targets) as tmps:
            for tmp, (data, mode) in zip(tmps, contents):
                write_private(tmp, data, mode)
    except BaseException:
        if made and not any(folder.iterdir()):  # the folder this call made goes too: a retry starts afresh
            folder.rmdir()
        raise
    written = targets
    return written


def register(sub: argparse._SubParsersAction) -> None:
    """``lfdlog tls init DIR``: a lab CA and host certificates (entry point ``lfdlog.commands``)."""
    p = sub.add_parser("tls", help="TLS for the lab network: make a lab CA and host certificates")
    tsub = p.add_subparsers(dest="tls_command", required=True)
    init = tsub.add_parser("init", help="a lab CA and a certificate per host in a new or empty folder (one holding files is refused; "
                           "nothing is overwritten)")
    init.description = ("Makes FOLDER (or takes an empty one) and writes ca.pem, ca.key and <host>.pem/.key for each host. A folder "
                        "that holds any file is refused with a sentence: a lab's keys live in a folder of their own, and no file is "
                        "ever overwritten.")
    init.add_argument("folder", help="the lab folder: new, or empty")
    init.add_argument("--hosts", default=",".join(DEFAULT_HOSTS), help=f"comma-separated host names (default {','.join(DEFAULT_HOSTS)})")
    init.add_argument("--ip", action="append", default=None, help="an IP address the hosts are reached at (repeatable; default 127.0.0.1)")
    init.add_argument("--dns", action="append", default=None, help="a DNS name the hosts are reached at (repeatable; default localhost)")
    init.add_argument("--days", type=int, default=VALID_DAYS)
    init.set_defaults(func=_cmd_init)


def _cmd_init(args: argparse.Namespace) -> int:
    hosts = [h.strip() for h in args.hosts.split(",")]
    if any(not h for h in hosts):
        raise InvalidInputError(f"--hosts {args.hosts!r} holds an empty host name: give comma-separated names, e.g. service,robot")
    written = make_lab(args.folder, hosts, args.ip or ["127.0.0.1"], args.dns or ["localhost"], args.days)
    for p in written:
        print(p)
    print(f"copy ca.pem and <host>.pem/.key to each host; keep {Path(args.folder) / 'ca.key'} off them")
    return 0
