"""`relayswarm certs`: a private CA and one certificate per party of a secure run.

Secure mode (`relayswarm run --secure`) authenticates every zenoh session with mutual TLS and
the router's access control matches sessions by the certificate's common name, so the CN *is*
the identity: `robot-K` may drive robot K only, `world` is the simulator (the only publisher of
sensor readings), `operator` watches the run, `router` is the TLS server. Keys are ECDSA P-256
(small, and accepted by rustls, which zenoh uses); private keys are written 0600.

Layout of DIR (the file names are what `relayswarm.secure` looks for):

    ca.pem ca.key                 the authority (keep ca.key off the robots)
    router.pem router.key         server certificate, SAN = the hosts given (127.0.0.1, localhost)
    world.pem world.key           client certificates, CN = the file stem
    operator.pem operator.key
    robot-1.pem robot-1.key ...
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

CA = "ca"
ROUTER = "router"
WORLD = "world"
OPERATOR = "operator"
DEFAULT_HOSTS = ("127.0.0.1", "localhost")
_ROBOT_CN = re.compile(r"^robot-([1-9][0-9]*)$")


def robot_cn(robot_id: int) -> str:
    """The common name that identifies robot K to the router's access control."""
    if robot_id < 1:
        raise ValueError(f"robot ids start at 1, got {robot_id}")
    return f"robot-{robot_id}"


def robot_id_of_cn(cn: str) -> int | None:
    """K for `robot-K`, None for any other common name."""
    m = _ROBOT_CN.match(cn)
    return int(m.group(1)) if m else None


@dataclass(frozen=True)
class Identity:
    """The three files a zenoh session needs to prove who it is and check who it talks to."""

    ca: Path
    cert: Path
    key: Path

    @classmethod
    def of(cls, certs_dir: Path, name: str) -> Identity:
        """`name`'s files in a directory made by `make_all`; missing files are a clear error."""
        ident = cls(certs_dir / f"{CA}.pem", certs_dir / f"{name}.pem", certs_dir / f"{name}.key")
        for p in (ident.ca, ident.cert, ident.key):
            if not p.is_file():
                raise ValueError(f"certificate file {p} does not exist (run `relayswarm certs`)")
        return ident


def _name(cn: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "relayswarm"),
            x509.NameAttribute(NameOID.COMMON_NAME, cn),
        ]
    )


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    pem = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(pem)
    os.chmod(path, 0o600)  # an existing file keeps its old mode through O_TRUNC


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def _validity(days: int) -> tuple[dt.datetime, dt.datetime]:
    now = dt.datetime.now(dt.UTC)
    return now - dt.timedelta(minutes=5), now + dt.timedelta(days=days)  # 5 min of clock skew


def _builder(
    subject: x509.Name,
    issuer: x509.Name,
    public_key: ec.EllipticCurvePublicKey,
    start: dt.datetime,
    end: dt.datetime,
    ca: bool,
) -> x509.CertificateBuilder:
    """The part a CA and an end-entity certificate share: names, key, validity, the
    constraints and key usage (a CA signs certificates; an end entity signs handshakes)."""
    return (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(issuer)
        .public_key(public_key)
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=ca,
                crl_sign=ca,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
    )


def make_ca(out: Path, days: int = 365) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    key = ec.generate_private_key(ec.SECP256R1())
    start, end = _validity(days)
    name = _name("relayswarm CA")
    cert = (
        _builder(name, name, key.public_key(), start, end, ca=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    _write_key(out / f"{CA}.key", key)
    _write_cert(out / f"{CA}.pem", cert)
    return cert, key


def _san(hosts: Iterable[str]) -> list[x509.GeneralName]:
    names: list[x509.GeneralName] = []
    for h in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    return names


def issue(
    out: Path,
    cn: str,
    ca: tuple[x509.Certificate, ec.EllipticCurvePrivateKey],
    *,
    server_hosts: Sequence[str] = (),
    days: int = 365,
) -> x509.Certificate:
    """An end-entity certificate for `cn` signed by the CA, written as `<cn>.pem` / `<cn>.key`.

    With server_hosts it is a TLS server certificate for those names/IPs (the router's);
    otherwise a client certificate (mutual TLS).
    """
    ca_cert, ca_key = ca
    key = ec.generate_private_key(ec.SECP256R1())
    start, end = _validity(days)
    usage = [ExtendedKeyUsageOID.SERVER_AUTH] if server_hosts else []
    usage.append(ExtendedKeyUsageOID.CLIENT_AUTH)  # a router may also dial other routers
    builder = (
        _builder(_name(cn), ca_cert.subject, key.public_key(), start, end, ca=False)
        .add_extension(x509.ExtendedKeyUsage(usage), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
            critical=False,
        )
    )
    if server_hosts:
        builder = builder.add_extension(
            x509.SubjectAlternativeName(_san(server_hosts)), critical=False
        )
    cert = builder.sign(ca_key, hashes.SHA256())
    _write_key(out / f"{cn}.key", key)
    _write_cert(out / f"{cn}.pem", cert)
    return cert


def make_all(
    out: Path, robots: int, hosts: Sequence[str] = DEFAULT_HOSTS, days: int = 365
) -> list[str]:
    """CA, router, world, operator and robot-1..robot-N in `out`; returns the CNs issued."""
    if robots < 1:
        raise ValueError(f"--robots must be at least 1, got {robots}")
    if not hosts:
        raise ValueError("the router certificate needs at least one host name or IP")
    out.mkdir(parents=True, exist_ok=True)
    ca = make_ca(out, days)
    issue(out, ROUTER, ca, server_hosts=hosts, days=days)
    names = [ROUTER, WORLD, OPERATOR, *(robot_cn(k) for k in range(1, robots + 1))]
    for cn in names[1:]:
        issue(out, cn, ca, days=days)
    return names


def common_name(cert_path: Path) -> str:
    """The CN of a PEM certificate (an agent started with robot-K's certificate is robot K)."""
    cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
    attrs = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    if not attrs:
        raise ValueError(f"certificate {cert_path} has no common name")
    value = attrs[0].value
    return value if isinstance(value, str) else value.decode()
