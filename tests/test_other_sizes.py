"""Other sizes and sample times: the MPC's weights from the model file, and horizons in
samples of the model (a 2x2 plant sampled every 60 s, a 4x4 every 5 s).

The controller's ``[controller]`` weights in ``mpm.toml`` are the mill's, one per mill
CV or MV; a model of another size takes its weights from its model file (defaults
sized to the file) and settings of the wrong size are refused naming the key. The
gate's delay check and the daemon's state warm-up follow the model's sample time.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from monitor.config import load_config
from monitor.errors import ConfigError
from monitor.gate import approval as gate
from monitor.runtime.plant import LivePlant
from monitor.runtime.scheduler import ModelInForce, PlantSchedule
from monitor.store.database import Store, StoreError
from sim.closed_loop import run_closed_loop, sample_times
from sim.model_file import read_model_file
from sim.model_messages import model_message_from_matrix
from sim.mpc import MPC, settings_for_model_file
from sim.plant import LinearPlant
from tests.signing_helpers import local_signer
from tests.test_other_plants import model_doc
from tests.test_service_store import keys as gate_keys

SIZES = [(2, 60.0), (4, 5.0)]


def write(tmp: Path, doc: dict[str, Any]) -> Path:
    path = tmp / "model.json"
    path.write_text(json.dumps(doc))
    return path


def short_horizon(settings: Any) -> Any:
    """The packaged controller with a horizon these plants' minutes need (and a QP that
    builds quickly)."""
    return dataclasses.replace(
        settings, prediction_horizon=200, control_horizon=40, constrained_steps=(5, 50, 200)
    )


@pytest.mark.parametrize(("n", "sample_s"), SIZES)
def test_the_weights_come_from_the_model_file_else_default_to_its_size(
    tmp_path: Path, n: int, sample_s: float
) -> None:
    doc = model_doc(n, sample_s)
    plain = read_model_file(write(tmp_path, doc)).mpc_weights()
    assert (len(plain.wy), len(plain.wdu), len(plain.wu)) == (n, n, n)
    doc["cvs"][0]["weight"] = 7.0
    doc["mvs"][n - 1]["move_weight"] = 0.5
    doc["mvs"][n - 1]["target_weight"] = 2.0
    given = read_model_file(write(tmp_path, doc)).mpc_weights()
    assert given.wy == (7.0, *plain.wy[1:])
    assert given.wdu == (*plain.wdu[:-1], 0.5)
    assert given.wu == (*plain.wu[:-1], 2.0)


@pytest.mark.parametrize(("n", "sample_s"), SIZES)
def test_the_mpc_on_the_files_weights_tracks_every_setpoint(
    tmp_path: Path, n: int, sample_s: float
) -> None:
    """Noise-free, the plant equal to the model: each CV's 5-unit step is reached
    (offset below 2% of the step) 3 h after it, and the packaged three-entry weights
    are refused for this model, naming the key."""
    mf = read_model_file(write(tmp_path, model_doc(n, sample_s)))
    base = short_horizon(load_config(None).controller)
    op = mf.operating_point
    assert op is not None
    with pytest.raises(ConfigError, match=rf"controller\.cv_weights: 3 values .* {n} CVs"):
        MPC(mf.model, base, op)
    t_h = sample_times(4.0, mf.model.sample_time_h)
    zeros = np.zeros((len(t_h), n))
    r = np.tile(op.y0, (len(t_h), 1))
    r[round(1.0 / mf.model.sample_time_h) :] += 5.0
    traj = run_closed_loop(
        LinearPlant(mf.model, op, zeros, zeros),
        MPC(mf.model, settings_for_model_file(base, mf), op),
        r,
        t_h,
    )
    assert np.all(np.abs(traj.y[-1] - r[-1]) < 0.02 * 5.0), traj.y[-1] - r[-1]


def test_a_bad_weight_in_the_model_file_is_one_line_naming_file_and_key(tmp_path: Path) -> None:
    doc = model_doc(2, 60.0)
    doc["cvs"][1]["weight"] = -1.0
    path = write(tmp_path, doc)
    out = subprocess.run(
        [sys.executable, "-m", "monitor.cli", "model", "check", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{path}: cvs[1].weight:" in lines[0], out.stderr


@pytest.mark.parametrize(("n", "sample_s"), SIZES)
def test_the_gates_delay_check_counts_the_horizon_in_the_models_samples(
    tmp_path: Path, n: int, sample_s: float
) -> None:
    """800 prediction steps: 13.3 h at 60 s, 1.1 h at 5 s. A proposed g21 delay of 2 h
    fits the first and not the second (at the mill's 10 s it would not fit either)."""
    mf = read_model_file(write(tmp_path, model_doc(n, sample_s)))
    op = mf.operating_point
    assert op is not None
    g21 = mf.model["g21"]
    elements = {"g21": {"k": g21.k, "a": g21.a, "th": 2.0, "se": {"k": None, "a": None}}}
    with Store(tmp_path) as store:
        plant = f"p{n}{n}"
        store.record_model(plant, 1, 0, mf.model.as_dict())
        proposal, _ = store.upsert_proposal(
            plant=plant,
            base_version=1,
            flagged=["g21"],
            window=(0, 720),
            t_h=720 * mf.model.sample_time_h,
            elements=elements,
            base_model={
                "model": mf.model.as_dict(),
                "operating_point": {
                    k: getattr(op, k).tolist()
                    for k in ("u0", "u_min", "u_max", "y0", "y_min", "y_max")
                },
            },
            detection={"flagged": ["g21"]},
            update={"elements": elements},
            run_id="",
        )
        gate.seal_proposal(store, proposal, local_signer("monitor"), b"evidence")
        checks = gate_keys(horizon_steps=800, large=True)  # a 2 h delay is a large change
        horizon_h = 800 * sample_s / 3600.0
        if horizon_h > 2.0:
            approved = gate.approve(
                store, proposal.id, who="erin", **checks, publish=lambda *_: None
            )
            assert approved.state == "approved"
        else:
            with pytest.raises(StoreError, match="delay_horizon: g21 delay 2 h >= horizon"):
                gate.approve(store, proposal.id, who="erin", **checks, publish=lambda *_: None)


@pytest.mark.parametrize(("n", "sample_s"), SIZES)
def test_the_state_warm_up_is_what_the_model_needs_in_its_own_samples(
    tmp_path: Path, n: int, sample_s: float
) -> None:
    """Slowest time constant 5 + 2(n-1) + (n-1) min, longest delay 1 min: the state is
    trusted ln(1/0.03) time constants (plus the delay) after an unknown start, counted
    in the model's samples; the configured 6 h is only the upper bound."""
    mf = read_model_file(write(tmp_path, model_doc(n, sample_s)))
    op = mf.operating_point
    assert op is not None
    settings = load_config(None).monitor
    sch = PlantSchedule(settings, mf.model.sample_time_h, n)
    sch.set_model(ModelInForce(mf.model, 0, op.u0, op.y0))
    sch.start(100)  # an unknown start: not the plant's first sample
    slowest_min = 5.0 + 3 * (n - 1)
    want_s = (np.log(1 / 0.03) * slowest_min + 1.0) * 60.0
    assert sch.anchor is not None
    assert sch.anchor.trusted_from - 100 == round(want_s / sample_s)
    assert want_s < settings.warmup_h * 3600.0


@pytest.mark.parametrize(("n", "sample_s"), SIZES)
def test_a_sample_an_hour_ahead_of_the_newest_is_future_in_the_models_samples(
    tmp_path: Path, n: int, sample_s: float
) -> None:
    mf = read_model_file(write(tmp_path, model_doc(n, sample_s)))
    assert mf.operating_point is not None
    plant = LivePlant(f"p{n}{n}", load_config(None).monitor)
    plant.build(model_message_from_matrix(mf.model, mf.operating_point, plant=plant.id), None, 0)
    streams = plant.streams
    assert streams is not None
    hour = round(3600.0 / sample_s)
    signal = f"cv/{mf.model.cv_names[0]}"
    assert streams.head == -1  # nothing yet: an hour ahead is seq hour - 1
    assert streams.offer(signal, hour, hour * streams.T, 1.0) == "future"
    assert streams.offer(signal, hour - 1, (hour - 1) * streams.T, 1.0) is None
    assert streams.offer(signal, 2 * hour, 2 * hour * streams.T, 1.0) == "future"
    assert streams.offer(signal, 2 * hour - 1, (2 * hour - 1) * streams.T, 1.0) is None
