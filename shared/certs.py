"""Certificates of the secure profile: one CA and one key + certificate per identity.

The core (:func:`new_ca`, :func:`issue`, :func:`problems`) builds and checks certificates
with the ``cryptography`` package and touches no file; :func:`make_certs` is the shell that
``doorway certs`` calls. A folder it wrote holds ``ca.pem`` (the CA certificate every process
trusts), ``ca.key`` (only needed to issue more: keep it off the hosts) and, per identity,
``<identity>.pem`` and ``<identity>.key`` (mode 0600). The identities are those of the
access-control table (:data:`shared.security.GRANTS`): every service of ``deploy/stack.yaml``
and ``cli``, the command line and the episode runner.

Nothing is ever overwritten: a second run keeps the CA and every certificate already there
and issues only the missing ones from that CA, so that certificates copied to other hosts stay
valid; a certificate that no longer fits (another CA, an expired one, a router certificate
without an address now asked for) is a one-line error naming the files to delete.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from dataclasses import dataclass, field
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

CA = "ca"
CERT_SUFFIX = ".pem"
KEY_SUFFIX = ".key"
ORGANIZATION = "doorway-explorer"
ROUTER = "router"
# Names a client may dial the router by on this host; a router reached on another address
# needs it in its certificate (``doorway certs --router-address``), since every client checks
# the router's certificate against the address it dials (verify_name_on_connect).
LOOPBACK_ADDRESSES = ("127.0.0.1", "::1", "localhost")
CA_DAYS = 3650
DAYS = 825  # leaf certificates: the longest validity browsers' CAs still accept


class CertError(ValueError):
    """A certificate folder that cannot be used or completed; the message is one line."""


def cert_path(certs_dir: str | Path, identity: str) -> Path:
    return Path(certs_dir) / f"{identity}{CERT_SUFFIX}"


def key_path(certs_dir: str | Path, identity: str) -> Path:
    return Path(certs_dir) / f"{identity}{KEY_SUFFIX}"


# ------------------------------------------------------------------------------- core
def _new_key() -> ec.EllipticCurvePrivateKey:
    # P-256: what rustls (Zenoh's TLS) verifies fastest among the curves it accepts.
    return ec.generate_private_key(ec.SECP256R1())


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, ORGANIZATION),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def new_ca(now: datetime.datetime, days: int = CA_DAYS) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """A self-signed CA that may sign leaf certificates only (path length 0)."""
    key = _new_key()
    name = _name(f"{ORGANIZATION} CA")
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, key_cert_sign=True, crl_sign=True,
                                         encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    return key, cert


def _san(addresses: list[str]) -> list[x509.GeneralName]:
    out: list[x509.GeneralName] = []
    for a in addresses:
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(a)))
        except ValueError:
            out.append(x509.DNSName(a))
    return out


def issue(ca_key: ec.EllipticCurvePrivateKey, ca_cert: x509.Certificate, identity: str,
          now: datetime.datetime, addresses: list[str] | None = None,
          days: int = DAYS) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """A key and a certificate for ``identity`` (its common name, which the router's
    access-control list matches). With ``addresses`` (the router's) it is a server
    certificate for those names; without, a client certificate only, so that a service's
    certificate can never pass for the router's."""
    key = _new_key()
    usage = [ExtendedKeyUsageOID.CLIENT_AUTH] + ([ExtendedKeyUsageOID.SERVER_AUTH] if addresses else [])
    b = (x509.CertificateBuilder().subject_name(_name(identity)).issuer_name(ca_cert.subject)
         .public_key(key.public_key()).serial_number(x509.random_serial_number())
         .not_valid_before(now - datetime.timedelta(minutes=5))
         .not_valid_after(min(now + datetime.timedelta(days=days), ca_cert.not_valid_after_utc))
         .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
         .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                      key_encipherment=False, data_encipherment=False,
                                      key_agreement=False, key_cert_sign=False, crl_sign=False,
                                      encipher_only=False, decipher_only=False), critical=True)
         .add_extension(x509.ExtendedKeyUsage(usage), critical=False)
         .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                        critical=False))
    if addresses:
        b = b.add_extension(x509.SubjectAlternativeName(_san(addresses)), critical=False)
    return key, b.sign(ca_key, hashes.SHA256())


def common_name(cert: x509.Certificate) -> str:
    attrs = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(attrs[0].value) if attrs else ""


def san_names(cert: x509.Certificate) -> list[str]:
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return []
    return [str(v) for v in san.get_values_for_type(x509.IPAddress)] + san.get_values_for_type(x509.DNSName)


def problems(cert: x509.Certificate, ca_cert: x509.Certificate, identity: str,
             now: datetime.datetime, addresses: list[str] | None = None) -> list[str]:
    """Why ``cert`` cannot serve as ``identity``'s certificate under ``ca_cert`` (signed by
    it, its common name, valid now, naming every one of ``addresses``); empty when it can."""
    out = []
    try:
        cert.verify_directly_issued_by(ca_cert)
    except (InvalidSignature, ValueError, TypeError) as exc:
        out.append(f"not issued by this folder's CA ({type(exc).__name__})")
    if common_name(cert) != identity:
        out.append(f"its common name is {common_name(cert)!r}, not {identity!r}")
    if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc:
        out.append(f"valid only {cert.not_valid_before_utc:%Y-%m-%d} to {cert.not_valid_after_utc:%Y-%m-%d}")
    named = {_canonical(n) for n in san_names(cert)}
    lacking = [a for a in addresses or [] if _canonical(a) not in named]
    if lacking:
        out.append(f"it does not name {', '.join(lacking)} (it names {', '.join(san_names(cert)) or 'nothing'})")
    return out


def _canonical(address: str) -> str:
    try:
        return str(ipaddress.ip_address(address))
    except ValueError:
        return address.lower()


# ------------------------------------------------------------------------------ shell
def _write(path: Path, data: bytes, mode: int) -> None:
    """Create ``path`` with ``mode`` from the start (a key is never readable by others, not
    even for a moment); an existing file is never replaced."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, mode)  # O_CREAT's mode is masked by the umask


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _cert_pem(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def _public(obj) -> bytes:
    return obj.public_key().public_bytes(serialization.Encoding.DER,
                                         serialization.PublicFormat.SubjectPublicKeyInfo)


def _load_cert(path: Path) -> x509.Certificate:
    try:
        return x509.load_pem_x509_certificate(path.read_bytes())
    except ValueError as exc:
        raise CertError(f"{path} is not a PEM certificate ({exc})") from None


@dataclass
class Made:
    """What :func:`make_certs` did: identities issued now, and those kept as they were."""

    out_dir: Path
    issued: list[str] = field(default_factory=list)
    kept: list[str] = field(default_factory=list)
    ca_issued: bool = False


def make_certs(out_dir: str | Path, identities: list[str], router_addresses: list[str],
               days: int = DAYS) -> Made:
    """Make (or complete) the certificate folder ``out_dir``; see the module doc. Raises
    :class:`CertError` (one line) for a folder it cannot complete without replacing a file."""
    out = Path(out_dir).resolve()
    now = datetime.datetime.now(datetime.timezone.utc)
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    made = Made(out)
    ca_pem, ca_key_file = cert_path(out, CA), key_path(out, CA)
    missing = [i for i in identities
               if not (cert_path(out, i).exists() and key_path(out, i).exists())]
    half = [i for i in identities if cert_path(out, i).exists() != key_path(out, i).exists()]
    if half:
        raise CertError(f"{out} holds only half of {', '.join(half)} (a .pem without its .key or "
                        "the other way round): delete what is left of them and run again")
    if ca_pem.exists():
        ca_cert = _load_cert(ca_pem)
        if now > ca_cert.not_valid_after_utc:
            raise CertError(f"the CA {ca_pem} expired on {ca_cert.not_valid_after_utc:%Y-%m-%d}: "
                            f"make a new folder")
        ca_key = None
        if missing:
            if not ca_key_file.exists():
                raise CertError(f"{out} lacks {', '.join(missing)} but has no ca.key to issue them "
                                "with: bring ca.key back, or make a new folder")
            ca_key = serialization.load_pem_private_key(ca_key_file.read_bytes(), password=None)
            if _public(ca_key) != _public(ca_cert):
                raise CertError(f"{ca_key_file} is not the key of {ca_pem}: make a new folder")
    elif any(cert_path(out, i).exists() for i in identities):
        raise CertError(f"{out} holds certificates but no ca.pem: make a new folder")
    else:
        ca_key, ca_cert = new_ca(now)
        _write(ca_key_file, _key_pem(ca_key), 0o600)
        _write(ca_pem, _cert_pem(ca_cert), 0o644)
        made.ca_issued = True
    for identity in identities:
        addresses = router_addresses if identity == ROUTER else None
        if identity not in missing:
            found = problems(_load_cert(cert_path(out, identity)), ca_cert, identity, now, addresses)
            if found:
                raise CertError(f"{cert_path(out, identity)} cannot stay: {'; '.join(found)}; delete it "
                                f"and {key_path(out, identity).name} to have it issued anew")
            made.kept.append(identity)
            continue
        key, cert = issue(ca_key, ca_cert, identity, now, addresses, days)
        _write(key_path(out, identity), _key_pem(key), 0o600)
        _write(cert_path(out, identity), _cert_pem(cert), 0o644)
        made.issued.append(identity)
    return made
