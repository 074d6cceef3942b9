"""The live loop without the bus: chunked runs, redesign restarts, approval checks, history."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from monitor.config import Config
from monitor.errors import ConfigError
from monitor.wire.payload import ApprovedModel, ElementParams
from sim.live import LiveLoop, check_approved
from sim.model import Element, paper_model
from sim.model_messages import approved_from_matrix
from sim.mpc import MPC
from sim.operating_point import PAPER_OPERATING_POINT as OP
from sim.scenario import SetpointChange, load_scenario
from sim.scenario_signals import ScenarioSignals
from tests.sim_process import offline_run

T = paper_model().sample_time_h


@pytest.mark.parametrize("scenario", ["gain-g21", "nominal-disturbed"])
def test_signals_do_not_depend_on_chunking(scenario: str) -> None:
    sc = load_scenario(scenario)
    one = ScenarioSignals(sc, 7, T).next(500)
    parts = ScenarioSignals(sc, 7, T)
    cut = [parts.next(k) for k in (1, 2, 97, 400)]
    assert np.array_equal(one[0], np.vstack([c[0] for c in cut]))
    assert np.array_equal(one[1], np.vstack([c[1] for c in cut]))
    other = ScenarioSignals(sc, 8, T).next(500)
    assert not np.array_equal(one[0], other[0])


def test_chunked_loop_equals_offline_closed_loop(config: Config) -> None:
    n = 700  # about 1.9 h: the 1 h LOAD step, then an extra move at 1.5 h
    extra = (SetpointChange(1.5, {"LOAD": 0.47}),)
    offline, _ = offline_run("nominal-disturbed", config, n, 11, extra)
    loop = LiveLoop(
        load_scenario("nominal-disturbed"), config.controller, seed=11, extra_setpoints=extra,
        chunk=37,
    )  # fmt: skip
    rows = [loop.step() for _ in range(n)]
    assert [r[0] for r in rows] == list(range(n))
    y = np.array([r[1] for r in rows])
    u = np.array([r[2] for r in rows])
    r = np.array([r[3] for r in rows])
    assert np.max(np.abs(y - offline.y)) <= 1e-12
    assert np.max(np.abs(u - offline.u)) <= 1e-9
    assert np.array_equal(r, offline.r)
    assert r[-1, 1] == 0.47 and np.ptp(u[:, 0]) > 1.0  # the moves really happened
    assert [loop.time_of(k) for k in (0, 359)] == offline.t_h[[0, 359]].tolist()


def test_restart_reproduces_the_running_estimator(config: Config) -> None:
    """A controller restarted from the record continues exactly like the one that ran."""
    offline, mpc = offline_run("gain-g21", config, 500, 3)
    fresh = MPC(paper_model(), config.controller, OP)
    fresh.restart_from(offline.u, offline.y)
    assert np.max(np.abs(fresh.x - mpc.x)) <= 1e-9 * max(1.0, np.max(np.abs(mpc.x)))
    assert np.max(np.abs(fresh.bias - mpc.bias)) <= 1e-12
    assert np.max(np.abs(fresh.u_prev - mpc.u_prev)) <= 1e-9
    y, r = offline.y[-1], offline.r[-1]
    assert np.max(np.abs(fresh.step(y, r).u - mpc.step(y, r).u)) <= 1e-7


def _approval(**changes: Element) -> ApprovedModel:
    model = paper_model().with_elements(changes) if changes else paper_model()
    return approved_from_matrix(model, plant="mill", proposal_id="p", approver="a", base_version=1)


def _with(approved: ApprovedModel, name: str, **params: float) -> ApprovedModel:
    e = approved.elements[name]
    elements = dict(approved.elements)
    elements[name] = ElementParams(
        params.get("k", e.k), params.get("a", e.a), params.get("th", e.th)
    )
    return ApprovedModel(**{**{f: getattr(approved, f) for f in approved.__struct_fields__},
                            "elements": elements})  # fmt: skip


@pytest.mark.parametrize(
    ("edit", "code"),
    [
        (lambda a: _with(a, "g21", k=math.nan), "non_finite"),
        (lambda a: _with(a, "g21", k=-a.elements["g21"].k), "gain_sign"),
        (lambda a: _with(a, "g11", a=-0.3), "unstable"),
        (lambda a: _with(a, "g22", a=0.0), "unstable"),
        (lambda a: _with(a, "g12", th=-0.01), "negative_delay"),
        (lambda a: _with(a, "g13", th=3.0), "delay_horizon"),
    ],
)
def test_check_approved_refuses(edit, code: str) -> None:  # type: ignore[no-untyped-def]
    good = _approval(g21=Element(1.5 * paper_model()["g21"].k, 1e-6, 0.0))
    assert check_approved(good, paper_model(), plant="mill", horizon_h=800 * T) is None
    reason = check_approved(edit(good), paper_model(), plant="mill", horizon_h=800 * T)
    assert reason is not None and reason.startswith(code + ":")


def test_check_approved_refuses_stale_and_foreign() -> None:
    good = _approval()
    v2 = paper_model().with_elements({"g21": Element(1e-3, 1e-6)})
    stale = check_approved(good, v2, plant="mill", horizon_h=1.0)
    assert stale is not None and stale.startswith("stale:") and "version 2" in stale
    foreign = check_approved(good, paper_model(), plant="other", horizon_h=1.0)
    assert foreign is not None and foreign.startswith("wrong_plant:")


def test_history_is_bounded_and_lists_models(config: Config) -> None:
    loop = LiveLoop(load_scenario("gain-g21"), config.controller, chunk=50)
    for _ in range(120):
        loop.step()
    v2 = loop.apply(_approval(g21=Element(1.5 * paper_model()["g21"].k, 1e-6, 0.0)))
    assert (v2.active_from_seq, loop.version) == (120, 2)
    for _ in range(30):
        loop.step()
    h = loop.history(100, 140, max_samples=10_000)
    assert (h.seq_from, h.seq_to) == (100, 140)
    assert h.cv["LOAD"] == loop.record.y[100:140, 1].tolist()
    assert h.mv["CFF"] == loop.record.u[100:140, 0].tolist()
    assert [m.version for m in h.model_versions] == [1, 2]
    assert h.model_versions[1].active_from_seq == 120
    early = loop.history(0, 50, max_samples=10_000)
    assert [m.version for m in early.model_versions] == [1]
    capped = loop.history(0, 10**9, max_samples=40)
    assert (capped.seq_from, capped.seq_to) == (110, 150)
    assert [m.version for m in capped.model_versions] == [1, 2]
    late = loop.history(130, 10**9, max_samples=10_000)
    assert [m.version for m in late.model_versions] == [2]


@pytest.mark.parametrize(
    ("flags", "needle"),
    [
        (["--speed", "0"], "--speed"),
        (["--speed", "fast"], "--speed"),
        (["--setpoint", "3:LOAD=0.7"], "outside the CV limits"),
        (["--setpoint", "LOAD=0.45"], "AT_H:CV=VALUE"),
        (["--duration-h", "-1"], "--duration-h"),
        (["--history-h", "nan"], "--history-h"),
        (["--plant", "a/b"], "plant"),
        (["--listen", "nowhere"], "--listen"),
    ],
)
def test_sim_flags_are_checked(
    flags: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from monitor.cli.main import main

    assert main(["sim", "nominal", *flags]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]


def test_state_file_of_another_run_is_refused(config: Config, tmp_path: Path) -> None:
    from sim.resume import RunState, load_state, replay, run_identity, save_state

    loop = LiveLoop(load_scenario("gain-g21"), config.controller, seed=2)
    path = tmp_path / "state.json"
    identity = run_identity(loop, "gain-g21.toml")
    save_state(path, RunState(identity=identity, next_seq=25))
    state = load_state(path, identity)
    assert state is not None and state.next_seq == 25
    replay(loop, state)
    assert loop.n == 25
    other = run_identity(LiveLoop(load_scenario("gain-g21"), config.controller, seed=3), "x")
    with pytest.raises(ConfigError, match="another run"):
        load_state(path, other)
    path.write_text("{broken")
    with pytest.raises(ConfigError, match="state file"):
        load_state(path, identity)
