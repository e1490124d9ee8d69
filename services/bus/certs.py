"""The stack's own certificates for its peer-mode bus: one per role, from a CA made for the stack.

Why (services/bus/access.py): in peer mode every process is both a server and a client of
the others, and Zenoh's user/password handshake authenticates only the session that dials.
With **mutual TLS** both ends of every link present a certificate, so each process knows
the role behind each of its links — the certificate's common name, ``piezolab-<role>`` —
and can apply the access-control rules itself, as a router does in the multi-host set-up.

``<data_dir>/bus-tls/`` (mode 0700) holds the CA's certificate ``ca.pem`` and, per role,
``<role>.pem`` and ``<role>.key`` (mode 0600). The first process that needs them generates
the whole directory under a private name and renames it into place, so two processes
starting together agree on one CA. **The CA's private key is never written**: it signs the
five role certificates and is dropped, so nobody, not even the stack, can mint another
certificate the bus would accept. Delete the directory to issue new ones (every process of
the stack must then restart, since each reads its files when it opens its session).

A process that can read the data directory can still present any role, as with the
bus-secret: the files are the stack's, protected by the file system like its API token.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import secrets
import shutil
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from services.bus.auth import ROLES, user_of
from services.config import ServiceSettings

CERTS_DIR = "bus-tls"
CA_FILE = "ca.pem"
VALID_DAYS = 3650  # a lab's stack outlives a year; the files are local and replaced by deleting the folder


@dataclass(frozen=True)
class RoleCertificate:
    """The files one role presents on the bus: the stack's CA, the role's certificate and its key."""

    ca: Path
    certificate: Path
    key: Path


def certificates_dir(settings: ServiceSettings) -> Path:
    return Path(settings.data_dir) / CERTS_DIR


def role_certificate(settings: ServiceSettings, role: str) -> RoleCertificate:
    """The certificate files of ``role`` on this stack's bus; generates the stack's set on first use."""
    user_of(role)  # names the role's field when it is not one
    folder = certificates_dir(settings)
    if not (folder / CA_FILE).exists():
        _create(folder)
    files = RoleCertificate(folder / CA_FILE, folder / f"{role}.pem", folder / f"{role}.key")
    for path in (files.certificate, files.key):
        if not path.exists():
            raise ValueError(f"{folder} has no {path.name} for the {role} role; delete {folder} to issue the "
                             f"stack's certificates again (then restart every process of the stack)")
    return files


def common_name(certificate: Path) -> str:
    """The common name of a PEM certificate (the role's bus user, ``piezolab-<role>``)."""
    loaded = x509.load_pem_x509_certificate(certificate.read_bytes())
    return loaded.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value


def _create(folder: Path) -> None:
    folder.parent.mkdir(parents=True, exist_ok=True)
    staging = folder.with_name(f".{CERTS_DIR}.{os.getpid()}.{secrets.token_hex(4)}")
    staging.mkdir(mode=0o700)
    try:
        _write_set(staging)
        try:
            # Whole or not at all: a process starting at the same moment sees no folder or the
            # complete one; of two that generate at once, the first rename wins.
            os.rename(staging, folder)
        except OSError:
            if not (folder / CA_FILE).exists():
                raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _write_set(folder: Path) -> None:
    now = datetime.datetime.now(datetime.timezone.utc)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=VALID_DAYS)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"piezolab bus CA {secrets.token_hex(4)}")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(start).not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                       data_encipherment=False, key_agreement=False, key_cert_sign=True,
                                       crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
          .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
          .sign(ca_key, hashes.SHA256()))
    _write(folder / CA_FILE, ca.public_bytes(serialization.Encoding.PEM), mode=0o644)
    # Every process both listens and dials, so each role's certificate serves both ends of a
    # link. The names are loopback's: the peer mesh lives on loopback (services/bus/config.py).
    names = x509.SubjectAlternativeName([x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1")),
                                         x509.IPAddress(ipaddress.ip_address("::1"))])
    for role in ROLES:
        key = ec.generate_private_key(ec.SECP256R1())
        certificate = (x509.CertificateBuilder()
                       .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, user_of(role))]))
                       .issuer_name(ca_name).public_key(key.public_key())
                       .serial_number(x509.random_serial_number()).not_valid_before(start).not_valid_after(end)
                       .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                       .add_extension(names, critical=False)
                       .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                             ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                       .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                                      critical=False)
                       .sign(ca_key, hashes.SHA256()))
        _write(folder / f"{role}.pem", certificate.public_bytes(serialization.Encoding.PEM), mode=0o644)
        _write(folder / f"{role}.key", key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                                          serialization.NoEncryption()), mode=0o600)


def _write(path: Path, data: bytes, *, mode: int) -> None:
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    with os.fdopen(descriptor, "wb") as file:
        file.write(data)
