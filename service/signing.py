"""Ed25519 signatures over the exact bytes a worker serves (artifacts and verification reports).

A certificate check (`service.trust`) proves that a controller does what its artifact claims;
it cannot say *who* produced it. A worker started with a signing key (`synth serve
--signing-key FILE`) signs every artifact and report it serves; a client given the workers'
public keys (`--trust-key FILE`, `SynthClient(trusted_keys=...)`) accepts only what one of them
signed. Keys are made by `scripts/make-test-pki.py` (or any Ed25519 PEM key).

What is signed: the domain-separated message

    b"synth-signature/1\\x00" + what + b"\\x00" + sha256(payload)

where `what` is ``artifact`` or ``report`` and `payload` the exact bytes served (an artifact is
served byte for byte as stored, so the signature holds across stores, relays and files). The
domain tag keeps a signature over a report from ever passing for one over an artifact.

On the wire a signature is JSON, sent in a reply's attachment (`service.protocol.ReplyMeta`):
``{"alg": "ed25519", "key": <32-byte public key, hex>, "sig": <64-byte signature, hex>}``.
A signature by a key the client does not trust is no signature.
"""
from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Iterable, Mapping
from pathlib import Path

from synth.errors import SpecError

ALGORITHM = "ed25519"
ARTIFACT, REPORT = "artifact", "report"
_DOMAIN = b"synth-signature/1\x00"


def signed_message(what: str, payload: bytes) -> bytes:
    """The bytes a signature is computed over (module docstring)."""
    if what not in (ARTIFACT, REPORT):
        raise ValueError(f"unknown signed object {what!r}")
    return _DOMAIN + what.encode("ascii") + b"\x00" + hashlib.sha256(payload).digest()


def _raw_public(key) -> bytes:
    from cryptography.hazmat.primitives import serialization
    return key.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)


class Signer:
    """A worker's Ed25519 private key.

    Parameters
    ----------
    private_key : cryptography Ed25519PrivateKey
    """

    def __init__(self, private_key):
        self._key = private_key
        self.public_key_hex = _raw_public(private_key.public_key()).hex()

    @classmethod
    def from_file(cls, path: str | Path) -> "Signer":
        """Read a PEM (PKCS#8, unencrypted) Ed25519 private key; SpecError naming `signing_key`."""
        from cryptography.hazmat.primitives import serialization
        from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
        try:
            key = serialization.load_pem_private_key(Path(path).read_bytes(), password=None)
        except (OSError, ValueError, TypeError) as exc:
            raise SpecError("signing_key", f"cannot read an Ed25519 private key from {path}: {exc}") from None
        if not isinstance(key, Ed25519PrivateKey):
            raise SpecError("signing_key", f"{path} is not an Ed25519 key")
        return cls(key)

    def sign(self, what: str, payload: bytes) -> dict:
        """The signature of `payload` as the JSON object sent on the wire."""
        return {"alg": ALGORITHM, "key": self.public_key_hex,
                "sig": self._key.sign(signed_message(what, payload)).hex()}


class TrustedKeys:
    """The workers' public keys a client accepts signatures from.

    Parameters
    ----------
    keys : iterable of cryptography Ed25519PublicKey
    """

    def __init__(self, keys: Iterable):
        self._keys = {_raw_public(k).hex(): k for k in keys}

    @classmethod
    def from_files(cls, paths: Iterable[str | Path]) -> "TrustedKeys":
        """Read PEM Ed25519 public keys; SpecError naming `trust_key` for one that is not."""
        from cryptography.hazmat.primitives import serialization
        from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey
        keys = []
        for path in paths:
            try:
                key = serialization.load_pem_public_key(Path(path).read_bytes())
            except (OSError, ValueError, TypeError) as exc:
                raise SpecError("trust_key", f"cannot read an Ed25519 public key from {path}: {exc}") from None
            if not isinstance(key, Ed25519PublicKey):
                raise SpecError("trust_key", f"{path} is not an Ed25519 public key")
            keys.append(key)
        return cls(keys)

    def __len__(self) -> int:
        return len(self._keys)

    def __contains__(self, key_hex: str) -> bool:
        return key_hex in self._keys

    def check(self, what: str, payload: bytes, signature: Mapping | None) -> str:
        """The hex public key that signed `payload`; raises `SignatureRefused` otherwise.

        Parameters
        ----------
        what : str
            ``artifact`` or ``report``.
        payload : bytes
            The exact bytes received.
        signature : mapping or None
            The signature object of the reply's attachment.
        """
        from cryptography.exceptions import InvalidSignature

        if not isinstance(signature, Mapping):
            raise SignatureRefused(f"the {what} is not signed (this client trusts {len(self)} worker key(s))")
        if signature.get("alg") != ALGORITHM:
            raise SignatureRefused(f"unsupported signature algorithm {signature.get('alg')!r}")
        key_hex = signature.get("key")
        if not isinstance(key_hex, str) or key_hex not in self._keys:
            raise SignatureRefused(f"the {what} is signed by a key this client does not trust "
                                   f"({str(key_hex)[:16]}...)")
        try:
            value = bytes.fromhex(str(signature.get("sig")))
            self._keys[key_hex].verify(value, signed_message(what, payload))
        except (ValueError, InvalidSignature):
            raise SignatureRefused(f"the {what}'s signature by {key_hex[:16]}... does not verify") from None
        return key_hex


class SignatureRefused(Exception):
    """A signature is missing, by an untrusted key, or does not verify."""


def public_key_hex(path: str | Path) -> str:
    """The hex raw public key of a PEM Ed25519 public or private key file (for logs and docs)."""
    from cryptography.hazmat.primitives import serialization
    data = Path(path).read_bytes()
    try:
        key = serialization.load_pem_public_key(data)
    except ValueError:
        key = serialization.load_pem_private_key(data, password=None).public_key()
    return _raw_public(key).hex()


@dataclasses.dataclass(frozen=True)
class Signed:
    """Bytes to serve and the signature object that goes with them (None when unsigned)."""
    payload: bytes
    signature: dict | None
