"""Signed reports: an Ed25519 key of the installation (made in ``<data_dir>/signing`` at first start, the private
key owner-only) signs the canonical JSON of every report; anyone with the public key (shown on the regulator
page, ``GET /api/signing-key``) can check that a report is unchanged and was made here.

Canonical JSON: sorted keys, no spaces, UTF-8, the ``signature`` member left out. :func:`verify` checks the
signature and then that every sha256 the report names (inputs, output maps, model, risk table, decision rule)
still matches the database, so a report stays checkable after the fact.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

ALGORITHM = "Ed25519"
KEY_FILE = "ed25519.pem"


def canonical_json(value: object) -> bytes:
    """One byte form of a JSON value: sorted keys, compact, UTF-8, and integral numbers written as integers (a
    JSON reader such as a browser's may read 1.0 back as 1)."""
    return json.dumps(_numbers(value), sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                      default=str).encode()


def canonical(report: dict) -> bytes:
    """The bytes a signature covers: the canonical JSON of the report without ``signature``."""
    return canonical_json({k: v for k, v in report.items() if k != "signature"})


def _numbers(value: object) -> object:
    if isinstance(value, float) and value.is_integer():
        return int(value)
    if isinstance(value, dict):
        return {str(k): _numbers(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_numbers(v) for v in value]
    return value


def digest(value: object) -> str:
    """sha256 of a JSON value's canonical form (risk tables and rules are hashed this way)."""
    return hashlib.sha256(canonical_json(value)).hexdigest()


class Signer:
    """The installation's key pair, loaded from (or first made in) ``folder``."""

    def __init__(self, folder: Path):
        path = folder / KEY_FILE
        if not path.exists():
            folder.mkdir(parents=True, exist_ok=True, mode=0o700)
            pem = Ed25519PrivateKey.generate().private_bytes(
                serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)  # never readable by others
            with os.fdopen(fd, "wb") as f:
                f.write(pem)
        self._key = serialization.load_pem_private_key(path.read_bytes(), password=None)
        raw = self._key.public_key().public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
        self.public_key = base64.b64encode(raw).decode()
        self.fingerprint = hashlib.sha256(raw).hexdigest()[:16]

    def sign(self, report: dict) -> dict:
        """``report`` with its ``signature`` member (algorithm, public key, sha256 of the canonical bytes)."""
        body = canonical(report)
        return {**report, "signature": {"algorithm": ALGORITHM, "public_key": self.public_key,
                                        "key_fingerprint": self.fingerprint,
                                        "signed_sha256": hashlib.sha256(body).hexdigest(),
                                        "value": base64.b64encode(self._key.sign(body)).decode()}}


def check_signature(report: dict, public_key: str) -> str | None:
    """None when ``report`` carries a valid signature by ``public_key``, else what is wrong."""
    sig = report.get("signature")
    if not isinstance(sig, dict) or sig.get("algorithm") != ALGORITHM:
        return "the report carries no Ed25519 signature"
    if sig.get("public_key") != public_key:
        return "signed with another key than this installation's"
    try:
        Ed25519PublicKey.from_public_bytes(base64.b64decode(public_key)).verify(
            base64.b64decode(str(sig.get("value", ""))), canonical(report))
    except (InvalidSignature, ValueError):
        return "the signature does not match the report's content: it was changed after signing"
    return None
