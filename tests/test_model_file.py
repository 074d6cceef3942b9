"""The model file: the built-in milling model, units, sizes, errors, approved export."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from monitor.errors import ConfigError
from monitor.gate import approval as gate
from monitor.gate.export import export_approved
from monitor.store.database import Store
from monitor.wire.approvals import open_bundle
from sim.model import paper_model
from sim.model_file import (
    builtin_model_path,
    model_file_dict,
    read_model_file,
    write_model_file,
)
from sim.operating_point import PAPER_OPERATING_POINT as OP
from sim.operating_point import OperatingPoint
from tests.signing_helpers import local_signer, local_trust

OP_FIELDS = ("u0", "u_min", "u_max", "y0", "y_min", "y_max")


def small_model(n_cv: int, n_mv: int, sample_s: float, unit: str) -> dict[str, Any]:
    """A model file of n_cv x n_mv first-order elements, time constants in ``unit``."""
    return {
        "format": "mpm-model",
        "format_version": 1,
        "plant": f"p{n_cv}{n_mv}",
        "sample_time_s": sample_s,
        "time_unit": unit,
        "cvs": [
            {"name": f"Y{i}", "unit": "%", "y0": 50, "min": 0, "max": 100} for i in range(n_cv)
        ],
        "mvs": [
            {"name": f"U{j}", "unit": "%", "u0": 50, "min": 0, "max": 100} for j in range(n_mv)
        ],
        "elements": {
            f"g{i + 1}{j + 1}": {
                "gain": 0.5 + i - j,
                "time_constant": 3.0 + i + j,
                "delay": 1.0 * j,
            }
            for i in range(n_cv)
            for j in range(n_mv)
        },
    }


def mpm(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "monitor.cli", *args], capture_output=True, text=True, timeout=120
    )


def test_builtin_milling_file_is_the_paper_model_and_operating_point() -> None:
    mf = read_model_file(builtin_model_path())
    assert mf.model == paper_model()
    assert mf.operating_point is not None and mf.plant == "mill"
    for f in OP_FIELDS:
        np.testing.assert_array_equal(getattr(mf.operating_point, f), getattr(OP, f))


@pytest.mark.parametrize(
    ("n_cv", "n_mv", "sample_s", "unit"), [(2, 2, 60.0, "min"), (4, 4, 1.0, "s"), (6, 6, 30.0, "s")]
)
def test_sizes_and_time_units_convert_to_hours(
    tmp_path: Path, n_cv: int, n_mv: int, sample_s: float, unit: str
) -> None:
    path = tmp_path / "m.json"
    path.write_text(json.dumps(small_model(n_cv, n_mv, sample_s, unit)))
    mf = read_model_file(path)
    unit_h = {"min": 1 / 60, "s": 1 / 3600}[unit]
    assert mf.model.shape == (n_cv, n_mv)
    assert math.isclose(mf.model.sample_time_h, sample_s / 3600)
    e = mf.model.elements[n_cv - 1][n_mv - 1]
    tc_h = (3.0 + n_cv - 1 + n_mv - 1) * unit_h
    gain = 0.5 + (n_cv - 1) - (n_mv - 1)
    assert math.isclose(e.static_gain, gain) and math.isclose(1 / e.a, tc_h)
    assert math.isclose(e.th, (n_mv - 1) * unit_h)


def test_write_then_read_is_identity_for_a_4x4(tmp_path: Path) -> None:
    src = tmp_path / "src.json"
    src.write_text(json.dumps(small_model(4, 4, 5.0, "s")))
    mf = read_model_file(src)
    assert mf.operating_point is not None
    out = write_model_file(tmp_path / "out.json", model_file_dict(mf.model, mf.operating_point))
    again = read_model_file(out)
    assert again.model == mf.model
    for f in OP_FIELDS:
        np.testing.assert_array_equal(
            getattr(again.operating_point, f), getattr(mf.operating_point, f)
        )


def test_plain_identify_json_is_read_without_operating_point(tmp_path: Path) -> None:
    plain = paper_model().as_dict()
    plain["elements"] = {n: {**e, "se": 0.1, "rms": 0.2} for n, e in plain["elements"].items()}
    plain["paper"] = {}
    path = tmp_path / "identified.json"
    path.write_text(json.dumps(plain))
    mf = read_model_file(path)
    assert mf.model == paper_model() and mf.operating_point is None


BAD = [
    (lambda d: d.update(format_version=2), "format_version"),
    (lambda d: d.update(sample_time_s="10"), "sample_time_s"),
    (lambda d: d.update(time_unit="day"), "time_unit"),
    (lambda d: d["cvs"][1].update(min=90), "cvs[1]"),
    (lambda d: d["mvs"][0].update(name="U 0"), "mvs[0].name"),
    (lambda d: d["elements"].pop("g12"), "elements.g12"),
    (lambda d: d["elements"].update(g13={"k": 1, "a": 1}), "elements.g13"),
    (lambda d: d["elements"]["g21"].update(time_constant=-1), "elements.g21.time_constant"),
    (lambda d: d["elements"]["g22"].update(delay=float("nan")), "elements.g22.delay"),
    (lambda d: d.update(colour="red"), "colour"),
]


@pytest.mark.parametrize(("spoil", "key"), BAD)
def test_a_bad_file_names_the_file_and_the_key(tmp_path: Path, spoil: Any, key: str) -> None:
    doc = small_model(2, 2, 10.0, "s")
    spoil(doc)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ConfigError) as err:
        read_model_file(path)
    message = str(err.value)
    assert message.startswith(f"{path}: {key}") and "\n" not in message


def test_model_check_cli_prints_the_model_or_one_line_exit_2(tmp_path: Path) -> None:
    ok = mpm("model", "check", str(builtin_model_path()), "--json")
    assert ok.returncode == 0, ok.stderr
    summary = json.loads(ok.stdout)
    assert summary["shape"] == [3, 3] and summary["sample_time_s"] == 10.0
    assert summary["elements"]["g21"] == paper_model()["g21"].as_dict()
    bad = tmp_path / "bad.toml"
    bad.write_text('format = "mpm-model"\nformat_version = 1\nsample_time_s = -1\n')
    out = mpm("model", "check", str(bad))
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and f"{bad}: sample_time_s" in out.stderr


def test_approved_proposal_exports_as_a_model_file_with_its_record(tmp_path: Path) -> None:
    base = {
        "model": paper_model().as_dict(),
        "operating_point": {k: getattr(OP, k).tolist() for k in OP_FIELDS},
    }
    g21 = {"k": 0.00107, "a": 1e-6, "th": 0.0, "se": {"k": 1e-5, "a": None, "th": None}}
    with Store(tmp_path / "state") as store:
        proposal, _ = store.upsert_proposal(
            plant="mill",
            base_version=1,
            flagged=["g21"],
            window=(0, 540),
            t_h=1.5,
            elements={"g21": g21},
            base_model=base,
            detection={"flagged": ["g21"]},
            update={"elements": {"g21": g21}},
        )
        with pytest.raises(ConfigError, match="pending"):
            export_approved(store, proposal.id, tmp_path / "out")
        gate.seal_proposal(store, proposal, local_signer("monitor"), b"evidence")
        sent: list[bytes] = []
        gate.approve(
            store,
            proposal.id,
            who="eng",
            note="ok",
            signer=local_signer("approval"),
            trust=local_trust(),
            max_change_factor=10.0,
            publish=lambda _p, raw: sent.append(raw),
        )
        path = export_approved(store, proposal.id, tmp_path / "out", sent[0])
        unsigned_bundle = export_approved(store, proposal.id, tmp_path / "plain")
    mf = read_model_file(path)
    assert mf.model.version == 2
    assert mf.model["g21"].k == 0.00107
    assert all(mf.model[n] == paper_model()[n] for n in ("g11", "g22", "g33"))
    assert mf.approval["proposal"]["id"] == proposal.id
    assert [d["action"] for d in mf.approval["audit"]] == ["filed", "approve"]
    assert mf.approval["evidence"]["detection"] == {"flagged": ["g21"]}
    assert isinstance(mf.operating_point, OperatingPoint)
    # The signed bundle beside the model verifies with the site's trust list.
    verified = open_bundle(json.dumps(mf.approval["signature"]).encode(), local_trust())
    assert verified.approved.proposal_id == proposal.id
    assert verified.approved.elements["g21"].k == mf.model["g21"].k
    # Without the bundle the monitor's signed proposal is still there.
    assert set(read_model_file(unsigned_bundle).approval["signature"]) == {"proposal"}


def test_mpm_approve_no_bus_writes_the_approved_model_file(tmp_path: Path) -> None:
    base = {
        "model": paper_model().as_dict(),
        "operating_point": {k: getattr(OP, k).tolist() for k in OP_FIELDS},
    }
    g21 = {"k": 0.00107, "a": 1e-6, "th": 0.0, "se": {"k": 1e-5, "a": None, "th": None}}
    with Store(tmp_path / "state") as store:
        proposal, _ = store.upsert_proposal(
            plant="mill",
            base_version=1,
            flagged=["g21"],
            window=(0, 540),
            t_h=1.5,
            elements={"g21": g21},
            base_model=base,
            detection={"flagged": ["g21"]},
            update={"elements": {"g21": g21}},
        )
        gate.seal_proposal(store, proposal, local_signer("monitor"), b"evidence")
    refused = mpm("approve", proposal.id, "--state-dir", str(tmp_path / "state"), "--no-bus")
    assert refused.returncode == 2 and "--model-dir" in refused.stderr
    out = mpm(
        "approve",
        proposal.id,
        "--state-dir",
        str(tmp_path / "state"),
        "--no-bus",
        "--model-dir",
        str(tmp_path / "models"),
    )
    assert out.returncode == 0, out.stderr
    (written,) = (tmp_path / "models").iterdir()
    mf = read_model_file(written)
    assert mf.model["g21"].k == 0.00107 and mf.model.version == 2
    assert open_bundle(json.dumps(mf.approval["signature"]).encode(), local_trust())
    with Store(tmp_path / "state") as store:
        assert store.proposal(proposal.id).state == "approved"
