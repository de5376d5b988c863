"""``vilc certs``: a lab's certificates for the two-machine setup (mutual TLS on the Zenoh router).

    vilc certs lab-certs --host controlpc.lab --host 10.0.0.1 --commander alice --viewer bob

makes (a missing CA is created, an existing one is reused, so people can be added later)::

    lab-certs/
      ca.pem                 the lab's CA certificate (public; every machine has a copy)
      ca-key.pem             the CA's private key (0600): stays with whoever issues certificates
      server/                copy to the Control PC:   vilc-server --router --tls-dir server/ ...
        ca.pem cert.pem key.pem
      commander-alice/       copy to alice's workstation: VILC_TLS_DIR=commander-alice/
        ca.pem cert.pem key.pem
      viewer-bob/
        ca.pem cert.pem key.pem

The role is the certificate's common name, exactly: ``vilc-commander`` or ``vilc-viewer`` (the server's is
``vilc-server``). Zenoh's access control matches ``cert_common_names`` exactly, so with the role as the CN
the router's rules are fixed (:func:`vilc.protocol.session.access_control`) and a person is added by
issuing a certificate, without touching the router. The person's name is in the subject's UID attribute
(shown by :func:`describe`). Certificates cannot be revoked: to shut someone out, make a new CA.

Keys are ECDSA P-256 (PKCS#8 PEM, unencrypted, mode 0600); every certificate's validity is ``days``.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
import sys
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from vilc.protocol.session import ROLE_CN, SERVER_CN, TLS_FILES

ROLES = tuple(ROLE_CN)  # ("commander", "viewer")
DEFAULT_DAYS = 825
_PERSON = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")


class CertError(ValueError):
    """A certificate cannot be made as asked; the message says why."""


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                            serialization.NoEncryption())
    # created 0600 from the start: the key is never readable by others, not even for a moment
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(pem)
    os.chmod(path, 0o600)  # an existing file keeps its mode under O_CREAT


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    os.chmod(path, 0o644)


def _name(cn: str, person: str | None = None, lab: str = "vilc lab") -> x509.Name:
    attrs = [x509.NameAttribute(NameOID.ORGANIZATION_NAME, lab), x509.NameAttribute(NameOID.COMMON_NAME, cn)]
    if person:
        attrs.append(x509.NameAttribute(NameOID.USER_ID, person))
    return x509.Name(attrs)


def _validity(days: int) -> tuple[dt.datetime, dt.datetime]:
    if not 1 <= days <= 36500:
        raise CertError(f"days: {days} is outside 1..36500")
    now = dt.datetime.now(dt.timezone.utc)
    return now - dt.timedelta(minutes=5), now + dt.timedelta(days=days)  # 5 min: clocks a little apart


def load_or_make_ca(folder: Path, lab: str = "vilc lab", days: int = 3650) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey, bool]:
    """The CA in ``folder`` (ca.pem, ca-key.pem), made when missing; returns (cert, key, made_now)."""
    folder.mkdir(parents=True, exist_ok=True)
    cert_path, key_path = folder / "ca.pem", folder / "ca-key.pem"
    if cert_path.exists() != key_path.exists():
        raise CertError(f"{folder}: one of ca.pem / ca-key.pem is missing; restore it or start a new folder")
    if cert_path.exists():
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
        key = serialization.load_pem_private_key(key_path.read_bytes(), None)
        return cert, key, False
    key = ec.generate_private_key(ec.SECP256R1())
    name = _name(f"{lab} vilc CA")
    start, end = _validity(days)
    ski = x509.SubjectKeyIdentifier.from_public_key(key.public_key())
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(start).not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False, key_cert_sign=True,
                                         crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(ski, critical=False)
            .sign(key, hashes.SHA256()))
    _write_key(key_path, key)
    _write_cert(cert_path, cert)
    return cert, key, True


def _issue(ca: tuple[x509.Certificate, ec.EllipticCurvePrivateKey], out: Path, subject: x509.Name,
           usage: x509.ObjectIdentifier, sans: list[x509.GeneralName], days: int, force: bool) -> Path:
    ca_cert, ca_key = ca
    if out.exists() and not force:
        raise CertError(f"{out} exists; pass --force to replace it")
    out.mkdir(parents=True, exist_ok=True)
    key = ec.generate_private_key(ec.SECP256R1())
    start, end = _validity(days)
    b = (x509.CertificateBuilder().subject_name(subject).issuer_name(ca_cert.subject).public_key(key.public_key())
         .serial_number(x509.random_serial_number()).not_valid_before(start).not_valid_after(end)
         .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
         .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False, key_encipherment=False,
                                      data_encipherment=False, key_agreement=False, key_cert_sign=False,
                                      crl_sign=False, encipher_only=False, decipher_only=False), critical=True)
         .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
         .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
         .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False))
    if sans:
        b = b.add_extension(x509.SubjectAlternativeName(sans), critical=False)
    cert = b.sign(ca_key, hashes.SHA256())
    _write_key(out / TLS_FILES["key"], key)
    _write_cert(out / TLS_FILES["cert"], cert)
    _write_cert(out / TLS_FILES["ca"], ca_cert)
    return out


def _host_names(hosts: list[str]) -> list[x509.GeneralName]:
    sans: list[x509.GeneralName] = []
    for h in hosts:
        h = h.strip().strip("[]")
        if not h:
            raise CertError("host: an empty host name")
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            if not re.match(r"^[A-Za-z0-9.\-]{1,253}$", h):
                raise CertError(f"host: {h!r} is neither an IP address nor a DNS name") from None
            sans.append(x509.DNSName(h.lower()))
    return sans


def make_server(folder: Path, hosts: list[str], days: int = DEFAULT_DAYS, force: bool = False) -> Path:
    """``folder/server/``: the Control PC's certificate, its SAN = ``hosts`` (names and IPs the
    workstations connect to; a client checks the name it connects to against them)."""
    if not hosts:
        raise CertError("host: give the Control PC's host name(s) or IP address(es) the workstations connect to")
    ca = load_or_make_ca(folder)[:2]
    return _issue(ca, folder / "server", _name(SERVER_CN), ExtendedKeyUsageOID.SERVER_AUTH, _host_names(hosts),
                  days, force)


def make_client(folder: Path, role: str, person: str, days: int = DEFAULT_DAYS, force: bool = False) -> Path:
    """``folder/<role>-<person>/``: a client certificate whose common name is the role's
    (``vilc-commander`` / ``vilc-viewer``), with the person in the subject's UID."""
    if role not in ROLE_CN:
        raise CertError(f"role: {role!r} is not one of {', '.join(ROLES)}")
    if not _PERSON.match(person or ""):
        raise CertError(f"name: {person!r} is not valid: use 1-64 letters, digits, '.', '_' or '-'")
    ca = load_or_make_ca(folder)[:2]
    return _issue(ca, folder / f"{role}-{person}", _name(ROLE_CN[role], person), ExtendedKeyUsageOID.CLIENT_AUTH,
                  [], days, force)


def describe(cert_path: Path | str) -> str:
    """One line: common name, person (UID), validity end, SANs."""
    cert = x509.load_pem_x509_certificate(Path(cert_path).read_bytes())
    cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    uid = cert.subject.get_attributes_for_oid(NameOID.USER_ID)
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        sans = [str(n.value) for n in san]
    except x509.ExtensionNotFound:
        sans = []
    out = f"CN={cn[0].value if cn else '?'}"
    if uid:
        out += f" person={uid[0].value}"
    if sans:
        out += f" SAN={','.join(sans)}"
    return out + f" valid until {cert.not_valid_after_utc:%Y-%m-%d}"


def run(folder: str, hosts: list[str], commanders: list[str], viewers: list[str], days: int, force: bool) -> int:
    """The ``vilc certs`` command; prints what it made. Returns the exit code."""
    root = Path(folder)
    try:
        _, _, made = load_or_make_ca(root)
        print(f"{'made' if made else 'using'} CA {root / 'ca.pem'} (keep {root / 'ca-key.pem'} private)")
        made_dirs = []
        if hosts:
            made_dirs.append(make_server(root, hosts, days, force))
        made_dirs += [make_client(root, "commander", p, days, force) for p in commanders]
        made_dirs += [make_client(root, "viewer", p, days, force) for p in viewers]
    except CertError as exc:
        print(f"vilc certs: {exc}", file=sys.stderr)
        return 2
    for d in made_dirs:
        print(f"  {d}/: {describe(d / TLS_FILES['cert'])}")
    if not made_dirs:
        print("nothing else asked: add --host H (the server), --commander NAME or --viewer NAME")
    return 0
