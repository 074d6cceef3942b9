"""``mpm keys``: the signing keys of this process (made on first use) and their trust entries.

``mpm keys init [--role R]`` makes the missing keys of the key directory (private file
0600); ``mpm keys show`` prints each key's id and the ``[[zenoh.trust]]`` entry a
verifier adds to trust it. The key directory is ``--dir``, else ``[zenoh] key_dir`` of
``--config``, else ``$MPM_KEY_DIR``, else ``keys`` in the user's configuration directory.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

__all__ = ["add_keys_command"]


def _directory(args: argparse.Namespace) -> Path:
    from monitor.config import load_config
    from monitor.operations.keys import key_dir

    return Path(args.dir) if args.dir else key_dir(load_config(args.config).zenoh)


def _roles(args: argparse.Namespace) -> list[str]:
    from monitor.wire.signing import ROLES

    return list(args.role or ROLES)


def _cmd_init(args: argparse.Namespace) -> int:
    from monitor.operations.keys import make_key

    d = _directory(args)
    for role in _roles(args):
        made = make_key(d, role)
        print(f"{role}: {'made' if made else 'kept'} {d / (role + '.key')}")
    return 0


def _cmd_show(args: argparse.Namespace) -> int:
    from monitor.operations.keys import read_public

    d = _directory(args)
    found: list[dict[str, Any]] = []
    for role in _roles(args):
        entry = read_public(d, role)
        if entry is None:
            continue
        from monitor.wire.signing import public_key_text

        found.append(
            {
                "role": role,
                "key_id": entry.key_id,
                "public_key": public_key_text(entry.public),
                "file": str(d / f"{role}.pub"),
            }
        )
    if args.json:
        print(json.dumps(found, indent=2))
        return 0 if found else 1
    if not found:
        print(f"no keys in {d} (mpm keys init makes them)")
        return 1
    for k in found:
        print(
            f'# {k["file"]}\n[[zenoh.trust]]\nname = "{args.name or k["role"]}"\n'
            f'role = "{k["role"]}"\nkey_id = "{k["key_id"]}"\n'
            f'public_key = "{k["public_key"]}"\n'
        )
    return 0


def add_keys_command(subparsers: Any) -> None:
    """``mpm keys init`` and ``mpm keys show``."""
    p = subparsers.add_parser("keys", help="signing keys: make them, print their trust entries")
    sub = p.add_subparsers(dest="keys_command", required=True)
    for name, func, what in (
        ("init", _cmd_init, "make the missing signing keys (private files 0600)"),
        ("show", _cmd_show, "print the keys' ids and [[zenoh.trust]] entries"),
    ):
        s = sub.add_parser(name, help=what)
        s.add_argument("--dir", help="key directory (default: see mpm keys --help)")
        s.add_argument("--config", help="mpm.toml whose [zenoh] key_dir to use")
        s.add_argument(
            "--role",
            action="append",
            choices=("monitor", "approval", "controller"),
            help="only this role (repeatable; default all three)",
        )
        if name == "show":
            s.add_argument("--json", action="store_true", help="print JSON")
            s.add_argument("--name", help="name written in the trust entries")
        s.set_defaults(func=func)
