"""Signed messages: Ed25519 envelopes over exact payload bytes, key ids and trust lists.

A signed message travels as an envelope ``{"schema": 1, "kind", "body", "sig",
"key_id"}``: ``body`` is the payload's bytes in base64 and ``sig`` the signature over
a per-kind context prefix followed by those bytes, so what is verified is exactly what
is parsed afterwards (no re-encoding, nothing to canonicalise) and one kind of message
cannot pass for another. A :class:`Trust` maps key ids to public keys, each allowed to
sign the kinds of its role (``monitor``: proposals; ``approval``: approvals;
``controller``: model announcements, events and history) until an optional
``not_after`` date. Every refusal is a :class:`SignatureRejected` saying why.
"""

from __future__ import annotations

import base64
import binascii
import datetime as dt
import hashlib
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

__all__ = [
    "KINDS",
    "MAX_ENVELOPE_BYTES",
    "ROLES",
    "Opened",
    "SignatureRejected",
    "Signer",
    "Trust",
    "TrustedKey",
    "digest",
    "key_id",
    "public_key_from_text",
    "public_key_text",
    "seal",
    "unseal",
]

ROLES: Mapping[str, tuple[str, ...]] = {
    "monitor": ("proposal", "plan"),
    "approval": ("approval", "plan_approval"),
    "controller": ("model", "event", "history"),
}
"""The kinds of message each role may sign."""
KINDS = tuple(k for kinds in ROLES.values() for k in kinds)
MAX_ENVELOPE_BYTES = 96 * 1024 * 1024
"""Largest envelope looked at (a signed history reply is the largest message)."""
_CONTEXT = {k: f"mpm/{k}/v1\0".encode() for k in KINDS}
_RAW = (serialization.Encoding.Raw, serialization.PublicFormat.Raw)


class SignatureRejected(ValueError):
    """A signed message that cannot be trusted; ``str()`` says why (one line)."""


def key_id(public: Ed25519PublicKey) -> str:
    """The 16-hex-digit id of a public key (a lookup hint: verification uses the key)."""
    return hashlib.sha256(public.public_bytes(*_RAW)).hexdigest()[:16]


def digest(body: bytes) -> str:
    """``sha256(body)`` in hex: what an approval names the proposal it approves by."""
    return hashlib.sha256(body).hexdigest()


def public_key_text(public: Ed25519PublicKey) -> str:
    """The raw 32-byte public key in base64 (how trust lists carry it)."""
    return base64.b64encode(public.public_bytes(*_RAW)).decode()


def public_key_from_text(text: str) -> Ed25519PublicKey:
    """Inverse of :func:`public_key_text`; ``ValueError`` if it is not a 32-byte key."""
    try:
        raw = base64.b64decode(text.strip(), validate=True)
    except binascii.Error as err:
        raise ValueError(f"public key is not base64: {err}") from None
    if len(raw) != 32:
        raise ValueError(f"public key is {len(raw)} bytes, expected 32")
    return Ed25519PublicKey.from_public_bytes(raw)


@dataclass(frozen=True)
class Signer:
    """A private key, the role it signs for and a name for messages."""

    key: Ed25519PrivateKey
    role: str
    name: str = ""

    @property
    def key_id(self) -> str:
        return key_id(self.key.public_key())

    def trusted(self) -> TrustedKey:
        """This key as a trust-list entry."""
        return TrustedKey(self.key.public_key(), self.role, self.name or self.role)


@dataclass(frozen=True)
class TrustedKey:
    """One trust-list entry: a public key, its role, a name, and the last day it holds."""

    public: Ed25519PublicKey
    role: str
    name: str
    not_after: dt.date | None = None

    @property
    def key_id(self) -> str:
        return key_id(self.public)


class Trust:
    """The keys a verifier trusts, by key id."""

    def __init__(self, keys: Iterable[TrustedKey] = ()) -> None:
        self.keys: dict[str, TrustedKey] = {}
        for k in keys:
            if k.role not in ROLES:
                raise ValueError(f"trust entry {k.name!r}: unknown role {k.role!r}")
            if k.key_id in self.keys and self.keys[k.key_id].role != k.role:
                raise ValueError(f"trust entry {k.name!r}: the same key with two roles")
            self.keys[k.key_id] = k

    def __len__(self) -> int:
        return len(self.keys)


@dataclass(frozen=True)
class Opened:
    """A verified envelope: the exact body bytes and who signed them."""

    body: bytes
    key_id: str
    signer: str


def seal(kind: str, body: bytes, signer: Signer) -> bytes:
    """The envelope of ``body`` signed by ``signer`` (whose role must cover ``kind``)."""
    if kind not in ROLES.get(signer.role, ()):
        raise ValueError(f"a {signer.role} key does not sign {kind} messages")
    sig = signer.key.sign(_CONTEXT[kind] + body)
    return json.dumps(
        {
            "schema": 1,
            "kind": kind,
            "body": base64.b64encode(body).decode(),
            "sig": base64.b64encode(sig).decode(),
            "key_id": signer.key_id,
        },
        separators=(",", ":"),
    ).encode()


def envelope_fields(envelope: bytes | Mapping[str, Any]) -> dict[str, Any]:
    """The parsed envelope (a mapping is taken as already parsed)."""
    if isinstance(envelope, Mapping):
        return dict(envelope)
    if len(envelope) > MAX_ENVELOPE_BYTES:
        raise SignatureRejected(f"envelope of {len(envelope)} bytes is too large")
    try:
        env = json.loads(envelope)
    except (ValueError, RecursionError) as err:
        raise SignatureRejected(f"not a signed envelope: {type(err).__name__}") from None
    if not isinstance(env, dict):
        raise SignatureRejected("not a signed envelope: not a JSON object")
    return env


def unseal(
    kind: str,
    envelope: bytes | Mapping[str, Any],
    trust: Trust,
    today: dt.date | None = None,
) -> Opened:
    """Verify ``envelope`` as a ``kind`` message from a key ``trust`` holds for it.

    Raises
    ------
    SignatureRejected
        Malformed, another kind, an unknown, expired or wrong-role key, or a signature
        that does not verify.
    """
    env = envelope_fields(envelope)
    if "sig" not in env or "body" not in env:
        raise SignatureRejected(f"unsigned: a plain message where a signed {kind} was expected")
    if env.get("schema") != 1:
        raise SignatureRejected(f"unknown envelope schema {env.get('schema')!r}")
    if env.get("kind") != kind:
        raise SignatureRejected(f"a {env.get('kind')!r} envelope where a {kind} was expected")
    kid = env.get("key_id")
    try:
        body = base64.b64decode(env["body"], validate=True)
        sig = base64.b64decode(env["sig"], validate=True)
    except (KeyError, TypeError, binascii.Error) as err:
        raise SignatureRejected(f"malformed envelope: {type(err).__name__}") from None
    entry = trust.keys.get(kid) if isinstance(kid, str) else None
    if entry is None or kind not in ROLES[entry.role]:
        raise SignatureRejected(f"{kind} signed by key {kid!r}, not trusted for {kind} messages")
    day = today or dt.datetime.now(dt.UTC).date()
    if entry.not_after is not None and day > entry.not_after:
        raise SignatureRejected(f"key {entry.name} ({kid}) expired on {entry.not_after}")
    try:
        entry.public.verify(sig, _CONTEXT[kind] + body)
    except InvalidSignature:
        raise SignatureRejected(f"bad {kind} signature for key {entry.name} ({kid})") from None
    return Opened(body, entry.key_id, entry.name)


def parse_trust_entries(raw: Any, error: Any) -> tuple[TrustedKey, ...]:
    """``[[zenoh.trust]]`` entries (``name``, ``role``, ``public_key``, optional
    ``key_id`` and ``not_after``); ``error(problem)`` builds the exception to raise."""
    if not isinstance(raw, list):
        raise error("expected an array of tables [[zenoh.trust]]")
    out = []
    for i, item in enumerate(raw):
        where = f"entry {i + 1}"
        if not isinstance(item, dict):
            raise error(f"{where}: expected a table")
        unknown = set(item) - {"name", "role", "public_key", "key_id", "not_after"}
        if unknown:
            raise error(f"{where}: unknown keys {sorted(unknown)}")
        role = item.get("role")
        if role not in ROLES:
            raise error(f"{where}: role {role!r}, expected one of {', '.join(ROLES)}")
        try:
            public = public_key_from_text(str(item.get("public_key", "")))
        except ValueError as err:
            raise error(f"{where}: {err}") from None
        if "key_id" in item and item["key_id"] != key_id(public):
            raise error(f"{where}: key_id {item['key_id']!r} is not the public key's")
        not_after = item.get("not_after")
        if not_after is not None and not isinstance(not_after, dt.date):
            raise error(f"{where}: not_after must be a date such as 2027-01-31")
        name = item.get("name", role)
        if not isinstance(name, str):
            raise error(f"{where}: name must be a string")
        out.append(TrustedKey(public, str(role), name, not_after))
    return tuple(out)
