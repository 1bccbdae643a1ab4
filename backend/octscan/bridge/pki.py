"""Certificates for an authenticated zenoh bus on one machine (mutual TLS on loopback).

``octscan demo`` makes a certificate authority of its own for each run, in a private directory
(mode 0700), and from it one certificate per process: ``bridge`` (the twin), ``controller`` and
``web``. Every zenoh link of the run is TLS with client certificates (``enable_mtls``): a session
without a certificate of this run's CA does not connect, so it neither receives nor sends
anything (tests/security/test_rogue_session.py). The CA's key is deleted once the certificates
are made: nothing can be signed for the run afterwards.

Each certificate names its role in its common name (``octscan-<role>``), which zenoh's access
control can match (``cert_common_names``), and 127.0.0.1 and localhost as subject alternative
names, since every process both listens and connects. EC P-256 keys, PKCS#8 PEM, mode 0600.
``scripts/zenoh_certs.sh`` makes the longer-lived set of ``configs/zenoh/secure/`` for several
hosts; this module is for one run on one host.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROLES = ("bridge", "controller", "web")
VALID_DAYS = 7
"""A run's certificates outlive any run; they are made again for the next one."""
USER_VALID_DAYS = 365
"""The user's set (:func:`ensure_user_pki`): made again once expired, or when one is missing."""


@dataclass(frozen=True)
class TlsFiles:
    """The files one process needs: the CA to trust, and its own certificate and key."""

    ca: Path
    certificate: Path
    key: Path
    role: str = ""
    """The role the certificate names (``octscan-<role>``): the session's access control is
    this role's (:mod:`octscan.bridge.acl`); "" for a certificate made elsewhere (none)."""

    @classmethod
    def of(cls, directory: str | Path, role: str) -> TlsFiles:
        d = Path(directory)
        return cls(d / "ca.pem", d / f"{role}.pem", d / f"{role}-key.pem", role)

    def missing(self) -> list[str]:
        return [str(p) for p in (self.ca, self.certificate, self.key) if not p.is_file()]


def _name(common_name: str) -> Any:
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "octscan"),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])  # fmt: skip


def _write_key(path: Path, key: Any) -> None:
    from cryptography.hazmat.primitives import serialization

    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())  # fmt: skip
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as out:
        out.write(data)


def make_run_pki(directory: str | Path, roles: tuple[str, ...] = ROLES,
                 valid_days: int = VALID_DAYS) -> Path:  # fmt: skip
    """A CA and one certificate per role in ``directory`` (made 0700); returns it.

    The CA's private key is never written: only ``ca.pem`` (to trust) is.
    """
    # Here, not at the top: every process reads TlsFiles, only the demo makes certificates.
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    d.chmod(0o700)
    now = datetime.datetime.now(datetime.UTC)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=valid_days)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = _name("octscan run CA")
    ca = (
        x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
        .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
        .not_valid_before(start).not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                     key_encipherment=False, data_encipherment=False,
                                     key_agreement=False, key_cert_sign=True, crl_sign=True,
                                     encipher_only=False, decipher_only=False), critical=True)
        .sign(ca_key, hashes.SHA256())
    )  # fmt: skip
    (d / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    loopback = ipaddress.ip_address("127.0.0.1")
    names = x509.SubjectAlternativeName([x509.DNSName("localhost"), x509.IPAddress(loopback)])
    for role in roles:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder().subject_name(_name(f"octscan-{role}"))
            .issuer_name(ca_name).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start).not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(names, critical=False)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .sign(ca_key, hashes.SHA256())
        )  # fmt: skip
        _write_key(d / f"{role}-key.pem", key)
        (d / f"{role}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return d


def _expired(certificate: Path, margin: datetime.timedelta) -> bool:
    from cryptography import x509

    try:
        cert = x509.load_pem_x509_certificate(certificate.read_bytes())
    except (OSError, ValueError):
        return True
    return cert.not_valid_after_utc - margin <= datetime.datetime.now(datetime.UTC)


def ensure_user_pki(directory: str | Path, log: Any = None) -> Path:
    """The host's certificates for ``octscan serve``, ``controller`` and ``bridge-sim``.

    Made in ``directory`` (0700) on first use, and again when a file is missing or a
    certificate expires within a day. Several processes starting at once make one set: the
    first takes a lock, the others wait for it and read its files.

    As for a run's set, the CA's key is never written, so nothing else can be signed for it;
    a lab's bridge on this host uses ``bridge.pem`` and ``bridge-key.pem`` with ``ca.pem``.
    """
    import fcntl

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True, mode=0o700)
    margin = datetime.timedelta(days=1)

    def current() -> bool:
        files = [TlsFiles.of(d, role) for role in ROLES]
        return all(not f.missing() for f in files) and not any(
            _expired(f.certificate, margin) for f in files
        )

    if current():
        return d
    fd = os.open(d / ".lock", os.O_WRONLY | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        if not current():  # another process may have made them while this one waited
            make_run_pki(d, valid_days=USER_VALID_DAYS)
            if log is not None:
                log(f"made this host's zenoh certificates in {d} (valid {USER_VALID_DAYS} days)")
    finally:
        os.close(fd)
    return d
