"""A store file that is not whole is refused by name; a store that cannot write keeps the
finding in memory and writes it later; a read-only store can still be read.

Real SQLite files throughout; ``mpm monitor`` runs as a real process for the refusals.
"""

from __future__ import annotations

import contextlib
import os
import sqlite3
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from monitor.cli.main import main
from monitor.store.database import DB_NAME, Store, StoreError
from monitor.store.maintenance import backup, counts
from monitor.store.outbox import Outbox
from tests.test_service_store import BASE, G21, file_finding


def _store_with_findings(path: Path) -> bytes:
    """A store holding a proposal and many verdicts, checkpointed; its bytes."""
    with Store(path) as store:
        file_finding(store)
        for seq in range(200):
            store.record_verdict("mill", _verdict(seq))
        store.conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    return (path / DB_NAME).read_bytes()


def _verdict(seq: int) -> dict[str, object]:
    return {
        "model_version": 1,
        "window": {"from_seq": 0, "to_seq": seq},
        "t_h": seq / 360,
        "status": "analysed",
        "flagged": ["g21"],
        "padding": "x" * 400,
    }


def _bad_stores(tmp_path: Path) -> dict[str, Path]:
    whole = _store_with_findings(tmp_path / "whole")
    contents = {
        "empty": b"",
        "truncated": whole[: len(whole) // 2],
        "garbage": bytes(range(256)) * 20,
    }
    out = {}
    for name, data in contents.items():
        d = tmp_path / name
        d.mkdir()
        (d / DB_NAME).write_bytes(data)
        out[name] = d
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    conn = sqlite3.connect(foreign / DB_NAME)
    conn.execute("CREATE TABLE notes (body TEXT)")
    conn.commit()
    conn.close()
    out["foreign"] = foreign
    return out


def test_bad_store_files_are_refused_naming_the_file(tmp_path: Path) -> None:
    for name, d in _bad_stores(tmp_path).items():
        size = (d / DB_NAME).stat().st_size
        for readonly in (False, True):
            with pytest.raises(StoreError, match=str(d / DB_NAME)):
                Store(d, readonly=readonly)
        # the file was not touched: nothing was created over it
        assert (d / DB_NAME).stat().st_size == size, name


def test_monitor_refuses_to_start_on_a_bad_store(tmp_path: Path) -> None:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    for name, d in _bad_stores(tmp_path).items():
        cmd = [sys.executable, "-m", "monitor.cli", "monitor", "--state-dir", str(d)]
        done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=60)
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2, (name, done.stderr)
        assert len(lines) == 1 and str(d / DB_NAME) in lines[0], (name, lines)
        assert "internal error" not in lines[0]
        check = subprocess.run(
            [sys.executable, "-m", "monitor.cli", "store", "check", "--state-dir", str(d)],
            capture_output=True,
            text=True,
            env=env,
            timeout=60,
        )
        assert check.returncode == 2 and str(d / DB_NAME) in check.stderr, (name, check.stderr)


def test_failed_writes_wait_in_memory_and_are_written_in_order(tmp_path: Path) -> None:
    store = Store(tmp_path)
    outbox = Outbox(store, retry_s=0.0)
    file_finding(store, to_seq=180)
    pages = store.conn.execute("PRAGMA page_count").fetchone()[0]
    store.conn.execute(f"PRAGMA max_page_count={pages}")  # the disk is full now
    filed: list[str] = []

    def propose(s: Store) -> str:
        p, _ = s.upsert_proposal(
            plant="mill",
            base_version=1,
            flagged=["g21", "g23"],
            window=(0, 540),
            t_h=1.5,
            elements=G21,
            base_model=BASE,
            detection={"padding": "x" * 20_000},
            update={},
        )
        return p.id

    assert not outbox.write("proposal", propose, filed.append)
    assert not outbox.write("verdict", lambda s: s.record_verdict("mill", _verdict(540)))
    for seq in (100, 200, 300):  # only the newest resume position is kept
        outbox.write("resume", lambda s, q=seq: s.save_resume("mill", q, 540), key="resume/mill")
    health = outbox.health()
    assert health["state"] == "degraded" and health["queued"] == 3
    assert health["queued_proposals"] == 1 and str(tmp_path / DB_NAME) in health["error"]
    assert filed == [] and len(store.proposals()) == 1
    assert not outbox.flush()  # still full: nothing lost, nothing written out of order
    assert outbox.health()["queued"] == 3
    store.conn.execute("PRAGMA max_page_count=1073741823")  # space again
    assert outbox.flush()
    assert outbox.health()["state"] == "ok" and outbox.health()["written_late"] == 3
    assert len(filed) == 1 and {p.id for p in store.proposals()} >= set(filed)
    assert [v["window"]["to_seq"] for v in store.verdicts("mill")] == [540]
    assert store.resume("mill") == {"last_seq": 300, "last_analysed_seq": 540}
    store.close()


@contextlib.contextmanager
def _read_only(path: Path) -> Iterator[None]:
    """``path`` read-only: a read-only tmpfs bind for root, file modes otherwise."""
    if os.geteuid() != 0:
        modes = {p: p.stat().st_mode for p in [path, *path.iterdir()]}
        for p in modes:
            p.chmod(0o555 if p.is_dir() else 0o444)
        try:
            yield
        finally:
            for p, mode in modes.items():
                p.chmod(mode)
        return
    mounted = subprocess.run(["mount", "--bind", str(path), str(path)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot bind-mount a read-only directory here: {mounted.stderr!r}")
    try:
        subprocess.run(["mount", "-o", "remount,bind,ro", str(path)], check=True)
        yield
    finally:
        subprocess.run(["umount", str(path)], check=True)


def test_gate_reads_a_read_only_store(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    state = tmp_path / "state"
    with Store(state) as store:
        p = file_finding(store)
    for side in state.iterdir():  # a store copied off a stopped daemon: no WAL files
        if side.name != DB_NAME:
            side.unlink()
    with _read_only(state):
        with pytest.raises(OSError):
            (state / "probe").write_text("x")
        args = ["--state-dir", str(state)]
        assert main(["proposals", *args]) == 0
        assert p.id in capsys.readouterr().out
        assert main(["show", p.id, "--no-effect", *args]) == 0
        assert f"proposal {p.id} for mill: pending" in capsys.readouterr().out
        assert main(["store", "check", *args]) == 0
        assert "ok" in capsys.readouterr().out
        assert main(["approve", p.id, *args]) == 2  # a decision cannot be recorded
        assert str(state / DB_NAME) in capsys.readouterr().err


def test_backup_is_a_whole_store_while_a_writer_is_open(tmp_path: Path) -> None:
    with Store(tmp_path / "live") as store:
        p = file_finding(store)
        store.record_verdict("mill", _verdict(540))  # in the WAL, not checkpointed
        target = backup(store, tmp_path)
        assert target == tmp_path / DB_NAME
        with pytest.raises(StoreError, match="exists already"):
            backup(store, target)
    with Store(tmp_path, readonly=True) as copy:
        assert [q.id for q in copy.proposals()] == [p.id]
        assert counts(copy)["verdicts"] == 1


def test_processes_creating_one_store_at_once_all_open_it(tmp_path: Path) -> None:
    """A new store appears whole (built aside, linked in): a process opening it while
    another creates it never sees the 0-byte file a bad store would be."""
    code = "import sys; from monitor.store.database import Store; Store(sys.argv[1]).close()"
    for round_ in range(5):
        state = tmp_path / f"state{round_}"
        procs = [
            subprocess.Popen(
                [sys.executable, "-c", code, str(state)], stderr=subprocess.PIPE, text=True
            )
            for _ in range(6)
        ]
        errors = [p.communicate(timeout=60)[1] for p in procs]
        assert [p.returncode for p in procs] == [0] * 6, errors
        assert sorted(f.name for f in state.iterdir() if not f.name.endswith(("-wal", "-shm"))) == [
            DB_NAME
        ]
        with Store(state) as store:
            assert store.proposals(all_states=True) == []
