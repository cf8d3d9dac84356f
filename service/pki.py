"""A small test PKI for Zenoh's mutual TLS, and Ed25519 keys for artifact signatures.

`make_test_pki(directory, workers=..., clients=..., intruders=...)` writes

```
ca.pem, ca.key                     the test certificate authority (self-signed, ECDSA P-256)
router.pem, router.key             the router's certificate: CN synth-router, SAN localhost/127.0.0.1/::1
<name>.pem, <name>.key             one certificate per worker, client and intruder, CN = <name>
<worker>.sign.key, <worker>.sign.pub   the worker's Ed25519 artifact-signing key pair (PEM);
                                   the router gets one too (`synth serve` as router is a worker)
```

Every certificate is signed by the one CA, so an "intruder" completes the TLS handshake (it is
authenticated) and only the access-control list keeps it from acting as a worker: the case the
tests need. The CA's key is written too (a test CA issues more certificates); a real deployment
keeps it offline. Keys are written with mode 0600.

Why ECDSA P-256 for TLS: rustls (Zenoh's TLS) accepts it, and so does every other TLS stack.
Why a separate Ed25519 key for signatures: the TLS key authenticates a *link* to the router; the
signing key makes a statement about *bytes* that anyone holding the public key can check later,
after any number of hops, stores and relays.
"""
from __future__ import annotations

import dataclasses
import datetime as _dt
import ipaddress
import os
from pathlib import Path

ROUTER_NAME = "synth-router"
VALID_DAYS = 30


@dataclasses.dataclass(frozen=True)
class Identity:
    """One certificate and its private key (PEM files)."""
    name: str            # the certificate's common name
    certificate: Path
    private_key: Path


@dataclasses.dataclass(frozen=True)
class TestPki:
    """What `make_test_pki` wrote."""
    directory: Path
    ca: Path
    router: Identity
    workers: tuple[Identity, ...]
    clients: tuple[Identity, ...]
    intruders: tuple[Identity, ...]

    def identity(self, name: str) -> Identity:
        for ident in (self.router, *self.workers, *self.clients, *self.intruders):
            if ident.name == name:
                return ident
        raise KeyError(name)

    def signing_key(self, worker: str) -> Path:
        return self.directory / f"{worker}.sign.key"

    def public_key(self, worker: str) -> Path:
        return self.directory / f"{worker}.sign.pub"


def _write(path: Path, data: bytes, private: bool = False) -> None:
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC
    fd = os.open(path, flags, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as handle:
        handle.write(data)


def _name(common_name: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "synth test PKI"),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _issue(common_name: str, ca_key, ca_name, *, is_ca: bool = False, hosts: tuple[str, ...] = ()):
    """A key pair and its certificate, signed by `ca_key` (self-signed when `ca_key` is None)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    key = ec.generate_private_key(ec.SECP256R1())
    subject = _name(common_name)
    now = _dt.datetime.now(_dt.timezone.utc)
    builder = (x509.CertificateBuilder()
               .subject_name(subject)
               .issuer_name(ca_name if ca_key is not None else subject)
               .public_key(key.public_key())
               .serial_number(x509.random_serial_number())
               .not_valid_before(now - _dt.timedelta(minutes=5))
               .not_valid_after(now + _dt.timedelta(days=VALID_DAYS))
               .add_extension(x509.BasicConstraints(ca=is_ca, path_length=0 if is_ca else None), critical=True))
    if is_ca:
        builder = builder.add_extension(x509.KeyUsage(
            digital_signature=True, key_cert_sign=True, crl_sign=True, content_commitment=False,
            key_encipherment=False, data_encipherment=False, key_agreement=False, encipher_only=False,
            decipher_only=False), critical=True)
    else:
        # Every identity may be either end of a link: a worker is a TLS client of the router, and
        # a router joins another router as a client too. The names let it be a server as well.
        sans: list = []
        for host in hosts or (common_name, "localhost", "127.0.0.1", "::1"):
            try:
                sans.append(x509.IPAddress(ipaddress.ip_address(host)))
            except ValueError:
                sans.append(x509.DNSName(host))
        builder = (builder
                   .add_extension(x509.SubjectAlternativeName(sans), critical=False)
                   .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                         ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                   .add_extension(x509.KeyUsage(
                       digital_signature=True, key_cert_sign=False, crl_sign=False, content_commitment=False,
                       key_encipherment=False, data_encipherment=False, key_agreement=False,
                       encipher_only=False, decipher_only=False), critical=True))
    certificate = builder.sign(ca_key if ca_key is not None else key, hashes.SHA256())
    return key, certificate


def _pem(key, certificate) -> tuple[bytes, bytes]:
    from cryptography.hazmat.primitives import serialization
    key_pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                serialization.NoEncryption())
    return key_pem, certificate.public_bytes(serialization.Encoding.PEM)


def write_signing_key(private_path: Path, public_path: Path) -> None:
    """A fresh Ed25519 key pair for artifact signatures, as PEM files (private 0600)."""
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    key = Ed25519PrivateKey.generate()
    _write(private_path, key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                           serialization.NoEncryption()), private=True)
    _write(public_path, key.public_key().public_bytes(serialization.Encoding.PEM,
                                                      serialization.PublicFormat.SubjectPublicKeyInfo))


def make_test_pki(directory: str | Path, *, workers: tuple[str, ...] = ("synth-worker-1", "synth-worker-2"),
                  clients: tuple[str, ...] = ("synth-client-1",),
                  intruders: tuple[str, ...] = ("synth-intruder",)) -> TestPki:
    """Create a test CA and one certificate per name in `directory` (created if missing).

    Parameters
    ----------
    directory : path
    workers, clients, intruders : tuple of str
        Common names. Workers also get an Ed25519 signing key pair. Intruders are signed by the
        same CA as everyone else (authenticated, not authorised).

    Returns
    -------
    TestPki
        The paths written.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    ca_key, ca_certificate = _issue("synth test CA", None, None, is_ca=True)
    key_pem, cert_pem = _pem(ca_key, ca_certificate)
    _write(directory / "ca.key", key_pem, private=True)
    _write(directory / "ca.pem", cert_pem)

    def issue(name: str, hosts: tuple[str, ...] = ()) -> Identity:
        key, certificate = _issue(name, ca_key, ca_certificate.subject, hosts=hosts)
        key_pem, cert_pem = _pem(key, certificate)
        ident = Identity(name, directory / f"{name}.pem", directory / f"{name}.key")
        _write(ident.private_key, key_pem, private=True)
        _write(ident.certificate, cert_pem)
        return ident

    router = issue(ROUTER_NAME)
    worker_ids = tuple(issue(n) for n in workers)
    for name in (ROUTER_NAME, *workers):   # `synth serve` as the router is a worker too
        write_signing_key(directory / f"{name}.sign.key", directory / f"{name}.sign.pub")
    return TestPki(directory, directory / "ca.pem", router, worker_ids,
                   tuple(issue(n) for n in clients), tuple(issue(n) for n in intruders))


def write_example_configs(pki: TestPki, endpoint: str = "tls/127.0.0.1:7447") -> list[Path]:
    """Zenoh json5 configurations for the identities of `pki` (`--zenoh-config` files).

    - ``router.json5``: a router listening on `endpoint` with mutual TLS and the access-control
      list that lets only the workers of `pki` act as workers (`service.config.access_control`);
    - ``<worker>.json5`` and ``<client>.json5`` (intruders too): client sessions that connect to
      `endpoint` with their own certificate.

    Returns the paths written. JSON is valid json5.
    """
    import json

    from service.config import TlsFiles, access_control

    written = []
    router_tls = TlsFiles(pki.ca, pki.router.certificate, pki.router.private_key)
    router = {"mode": "router", "listen": {"endpoints": [endpoint]},
              "scouting": {"multicast": {"enabled": False}},
              "transport": {"link": {"protocols": ["tls"], "tls": router_tls.zenoh_json()}},
              "access_control": access_control([w.name for w in pki.workers])}
    path = pki.directory / "router.json5"
    path.write_text(json.dumps(router, indent=2) + "\n")
    written.append(path)
    for ident in (*pki.workers, *pki.clients, *pki.intruders):
        tls = TlsFiles(pki.ca, ident.certificate, ident.private_key)
        config = {"mode": "client", "connect": {"endpoints": [endpoint]},
                  "scouting": {"multicast": {"enabled": False}},
                  "transport": {"link": {"protocols": ["tls"], "tls": tls.zenoh_json()}}}
        path = pki.directory / f"{ident.name}.json5"
        path.write_text(json.dumps(config, indent=2) + "\n")
        written.append(path)
    return written
