"""Signing keys on disk: one Ed25519 key per role, private file 0600, made on first use.

A key directory holds ``<role>.key`` (PKCS8 PEM, created 0600 and never wider, in a
directory made 0700) and ``<role>.pub`` (the public key in base64) for the roles
``monitor``, ``approval`` and ``controller``. Where it is: ``[zenoh] key_dir``, else
the environment's ``MPM_KEY_DIR``, else ``keys`` in the user's configuration
directory. Without a ``[[zenoh.trust]]`` list a process trusts the public keys of its
own key directory, each for its role (one machine, one user: the demo and the by-hand
run), and makes the missing keys there; with a list it trusts exactly the list.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import stat
from pathlib import Path

from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from monitor.errors import ConfigError
from monitor.wire.signing import (
    ROLES,
    Signer,
    Trust,
    TrustedKey,
    public_key_from_text,
    public_key_text,
)
from monitor.wire.transport import ZenohSettings

__all__ = [
    "default_key_dir",
    "key_dir",
    "load_signer",
    "make_key",
    "read_public",
    "signer_for",
    "trust_for",
]

KEY_DIR_ENV = "MPM_KEY_DIR"


def default_key_dir() -> Path:
    """``keys`` under the user's configuration directory (``platformdirs``)."""
    import platformdirs

    return Path(platformdirs.user_config_dir("mpm-monitor", appauthor=False)) / "keys"


def key_dir(settings: ZenohSettings) -> Path:
    """The key directory of a process with these ``[zenoh]`` settings."""
    if settings.key_dir:
        return Path(settings.key_dir)
    env = os.environ.get(KEY_DIR_ENV)
    return Path(env) if env else default_key_dir()


def _check_role(role: str) -> None:
    if role not in ROLES:
        raise ValueError(f"unknown key role {role!r}, expected one of {', '.join(ROLES)}")


def make_key(directory: Path, role: str) -> bool:
    """Create ``<role>.key`` and ``<role>.pub`` in ``directory`` unless the key exists;
    whether it was made. Safe against another process making it at the same time."""
    _check_role(role)
    try:
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"{directory}: cannot create the key directory: {err}") from err
    path = directory / f"{role}.key"
    if path.exists() and (directory / f"{role}.pub").exists():
        return False
    with open(directory / ".lock", "a") as lock:  # one maker at a time, key and .pub together
        fcntl.flock(lock, fcntl.LOCK_EX)
        if path.exists():
            return False
        key = Ed25519PrivateKey.generate()
        pem = key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
        pub_tmp = directory / f".{role}.pub.{os.getpid()}"
        pub_tmp.write_text(public_key_text(key.public_key()) + "\n")
        os.replace(pub_tmp, directory / f"{role}.pub")
        key_tmp = directory / f".{role}.key.{os.getpid()}"
        with contextlib.suppress(FileNotFoundError):
            key_tmp.unlink()  # a crashed maker's leftover, whatever its mode
        fd = os.open(key_tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(pem)
        os.replace(key_tmp, path)  # never seen half written
    return True


def load_signer(directory: Path, role: str, name: str = "") -> Signer:
    """The ``role`` key of ``directory``; refused if group or others can read it."""
    _check_role(role)
    path = directory / f"{role}.key"
    try:
        st = path.stat()
        if st.st_mode & 0o077 or st.st_uid != os.geteuid():
            raise ConfigError(
                f"{path}: mode {stat.S_IMODE(st.st_mode):o}, owner uid {st.st_uid}; a private "
                "key must be mode 600 and ours (chmod 600 it)"
            )
        key = serialization.load_pem_private_key(path.read_bytes(), None)
    except (OSError, ValueError) as err:
        raise ConfigError(f"{path}: cannot read the {role} key: {err}") from err
    if not isinstance(key, Ed25519PrivateKey):
        raise ConfigError(f"{path}: not an Ed25519 private key")
    return Signer(key, role, name or role)


def read_public(directory: Path, role: str) -> TrustedKey | None:
    """The ``<role>.pub`` of ``directory`` as a trust entry, ``None`` if there is none."""
    path = directory / f"{role}.pub"
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the public key: {err}") from err
    try:
        return TrustedKey(public_key_from_text(text), role, f"{role}@{directory}")
    except ValueError as err:
        raise ConfigError(f"{path}: {err}") from err


def signer_for(settings: ZenohSettings, role: str) -> Signer:
    """This process's ``role`` key, made on first use in its key directory."""
    directory = key_dir(settings)
    make_key(directory, role)
    return load_signer(directory, role, settings.user or "")


def trust_for(settings: ZenohSettings) -> Trust:
    """The keys this process trusts: ``[[zenoh.trust]]``, else its own key directory's
    (the missing ones made, so every process of a one-machine run agrees at once)."""
    if settings.trust:
        return Trust(settings.trust)
    directory = key_dir(settings)
    entries = []
    for role in ROLES:
        with contextlib.suppress(FileExistsError):
            make_key(directory, role)
        entry = read_public(directory, role)
        if entry is not None:
            entries.append(entry)
    return Trust(entries)
