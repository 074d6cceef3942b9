"""Key files, trust lists and envelopes: what is refused, and why, in one line.

Real files in a temporary key directory: keys are made 0600 and refused when wider,
``mpm keys show`` prints entries that, pasted into ``[[zenoh.trust]]``, are exactly what
a verifier trusts; a tampered body, another kind, a key of another role or past its
``not_after`` day are each refused by :func:`~monitor.wire.signing.unseal`.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import stat
from pathlib import Path

import pytest

from monitor.cli.main import main
from monitor.config import load_config
from monitor.errors import ConfigError
from monitor.operations.keys import load_signer, make_key, trust_for
from monitor.wire.signing import SignatureRejected, Trust, TrustedKey, seal, unseal


def test_keys_are_made_once_private_and_refused_when_readable(tmp_path: Path) -> None:
    d = tmp_path / "keys"
    assert make_key(d, "monitor") is True
    assert make_key(d, "monitor") is False  # kept, not replaced
    key = d / "monitor.key"
    assert stat.S_IMODE(key.stat().st_mode) == 0o600
    assert stat.S_IMODE(d.stat().st_mode) == 0o700
    signer = load_signer(d, "monitor")
    assert (d / "monitor.pub").read_text().strip()
    os.chmod(key, 0o640)
    with pytest.raises(ConfigError, match=r"monitor\.key: mode 640.*chmod 600"):
        load_signer(d, "monitor")
    os.chmod(key, 0o600)
    assert load_signer(d, "monitor").key_id == signer.key_id


def test_keys_show_entries_are_what_a_verifier_trusts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = tmp_path / "approver-keys"
    assert main(["keys", "init", "--dir", str(d), "--role", "approval"]) == 0
    capsys.readouterr()
    assert main(["keys", "show", "--dir", str(d), "--name", "jdoe"]) == 0
    entry = capsys.readouterr().out
    toml = tmp_path / "controller.toml"
    toml.write_text(f'[zenoh]\nkey_dir = "{tmp_path / "ctl"}"\n{entry}')
    settings = load_config(toml).zenoh
    trust = trust_for(settings)
    signer = load_signer(d, "approval")
    assert list(trust.keys) == [signer.key_id]
    assert trust.keys[signer.key_id].name == "jdoe"
    opened = unseal("approval", seal("approval", b"{}", signer), trust)
    assert opened.signer == "jdoe" and opened.body == b"{}"
    # ... and a key of the verifier's own directory is not trusted once a list is given.
    make_key(tmp_path / "ctl", "monitor")
    own = load_signer(tmp_path / "ctl", "monitor")
    with pytest.raises(SignatureRejected, match="not trusted for proposal"):
        unseal("proposal", seal("proposal", b"{}", own), trust)
    assert main(["keys", "show", "--dir", str(d), "--json"]) == 0
    (shown,) = json.loads(capsys.readouterr().out)
    assert shown["key_id"] == signer.key_id and shown["role"] == "approval"


@pytest.mark.parametrize(
    ("entry", "problem"),
    [
        ('role = "approver"\npublic_key = "{pub}"', "role 'approver'"),
        ('role = "approval"\npublic_key = "AAAA"', "public key is 3 bytes"),
        ('role = "approval"\npublic_key = "{pub}"\nkey_id = "00"', "key_id '00'"),
        ('role = "approval"\npublic_key = "{pub}"\nnot_after = "soon"', "not_after"),
        ('role = "approval"\npublic_key = "{pub}"\nowner = "x"', "unknown keys"),
    ],
)
def test_a_bad_trust_entry_names_the_file_and_the_key(
    tmp_path: Path, entry: str, problem: str
) -> None:
    make_key(tmp_path / "k", "approval")
    pub = (tmp_path / "k" / "approval.pub").read_text().strip()
    toml = tmp_path / "mpm.toml"
    toml.write_text("[[zenoh.trust]]\n" + entry.replace("{pub}", pub) + "\n")
    with pytest.raises(ConfigError) as err:
        load_config(toml)
    assert str(toml) in str(err.value) and "zenoh.trust" in str(err.value)
    assert problem in str(err.value)


def test_unseal_refuses_tampering_kind_confusion_roles_and_expired_keys(tmp_path: Path) -> None:
    make_key(tmp_path, "monitor")
    make_key(tmp_path, "controller")
    monitor = load_signer(tmp_path, "monitor")
    controller = load_signer(tmp_path, "controller")
    day = dt.date(2027, 1, 31)
    trust = Trust(
        [
            TrustedKey(monitor.key.public_key(), "monitor", "mon", not_after=day),
            controller.trusted(),
        ]
    )
    env = json.loads(seal("proposal", b'{"k":1.0}', monitor))
    assert unseal("proposal", env, trust, today=day).body == b'{"k":1.0}'
    tampered = {**env, "body": "eyJrIjo1MC4wfQ=="}  # {"k":50.0}
    with pytest.raises(SignatureRejected, match="bad proposal signature"):
        unseal("proposal", tampered, trust, today=day)
    with pytest.raises(SignatureRejected, match="where a model was expected"):
        unseal("model", env, trust, today=day)
    relabelled = {**env, "kind": "model"}  # the signature covers the kind's prefix
    with pytest.raises(SignatureRejected, match="not trusted for model"):
        unseal("model", relabelled, trust, today=day)
    with pytest.raises(SignatureRejected, match="expired on 2027-01-31"):
        unseal("proposal", env, trust, today=day + dt.timedelta(days=1))
    with pytest.raises(ValueError, match="does not sign proposal"):
        seal("proposal", b"{}", controller)
    with pytest.raises(SignatureRejected, match="unsigned: a plain message"):
        unseal("model", b'{"schema": 1, "plant": "mill", "version": 2}', trust)
