"""Certificates for zenoh TLS between machines: one CA, the cell's certificate, clients'.

``cellctl certs DIR`` writes::

    ca.pem  ca.key          the certificate authority (keep ca.key offline once done)
    cell.pem  cell.key      the daemon: server and client use (its in-process worker connects too)
    client.pem  client.key  operators and `cellctl worker` machines (mutual TLS)

Keys are ECDSA P-256, written with mode 0600; certificates are valid for
``days`` days. The cell certificate names the hosts clients connect to (zenoh checks
the name against ``--connect``'s host).
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from pathlib import Path


def _name(common_name: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "cellctl"),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _san(hosts: list[str]):
    from cryptography import x509

    names = []
    for h in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    return x509.SubjectAlternativeName(names)


def _write(path: Path, data: bytes, private: bool) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)


def _key_pem(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def make_certificates(directory: str | Path, hosts: list[str], days: int = 825) -> list[Path]:
    """Write a CA, a cell certificate for ``hosts`` and a client certificate into ``directory``.

    Parameters
    ----------
    directory : path
        Created (mode 0700) if missing; existing files are replaced.
    hosts : list of str
        IP addresses and DNS names the cell is reached by (e.g. 127.0.0.1, cell3.lab).
    days : int
        Validity of every certificate.

    Returns
    -------
    list of Path
        The files written.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    now = datetime.datetime.now(datetime.timezone.utc)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (x509.CertificateBuilder().subject_name(_name("cellctl CA")).issuer_name(_name("cellctl CA"))
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(start).not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False,
                                       data_encipherment=False, key_agreement=False,
                                       encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    def leaf(stem: str, cn: str, names: list[str], usages) -> None:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(ca.subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(_san(names), critical=False)
                .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
                .sign(ca_key, hashes.SHA256()))
        _write(d / f"{stem}.key", _key_pem(key), private=True)
        _write(d / f"{stem}.pem", cert.public_bytes(serialization.Encoding.PEM), private=False)
        written.extend([d / f"{stem}.pem", d / f"{stem}.key"])

    _write(d / "ca.key", _key_pem(ca_key), private=True)
    _write(d / "ca.pem", ca.public_bytes(serialization.Encoding.PEM), private=False)
    written = [d / "ca.pem", d / "ca.key"]
    both = [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
    leaf("cell", hosts[0], hosts, both)
    leaf("client", "cellctl client", ["cellctl-client"], [ExtendedKeyUsageOID.CLIENT_AUTH])
    return written
