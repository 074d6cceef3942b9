"""The bridge's hold rule: which report a grid point takes, with asyncua's own data values.

A subscription reports a tag only when it changes, so a constant set-point is reported
once. The grid point is cut at ``t_n + T/2`` on the bridge's clock, and the tag's next
report (stamped after the cut-off) may reach the bridge before the grid point is cut
when the bridge runs late: its value until then is still the value, however old.
These checks feed :meth:`OpcUaBridge._take` real ``ua.DataValue`` objects stamped in
the past (plant time is wall time here) and read :meth:`OpcUaBridge.value_at`.
"""

from __future__ import annotations

import asyncio
import time
from datetime import UTC, datetime
from pathlib import Path

import pytest

from monitor.bridge.opcua import OpcUaBridge
from monitor.bridge.site import load_site
from tests.test_opcua_bridge import SAMPLE_S, TAGS, model_file

ua = pytest.importorskip("asyncua").ua

NODE = "ns=2;s=plant.Y0_SP"
MAX_HOLD_S = 3.0 * SAMPLE_S


@pytest.fixture
def bridge(tmp_path: Path) -> OpcUaBridge:
    model_file(tmp_path / "model.json")
    tags = "".join(f'[[tag]]\nnode = "ns=2;s=plant.{t}"\nsignal = "{t}"\n' for t in TAGS)
    (tmp_path / "site.toml").write_text(
        f'[plant]\nname = "p22"\nmodel = "model.json"\nmax_hold_s = {MAX_HOLD_S}\n'
        "max_wait_s = 1e6\n"  # a late server is waited for as long as a test may run
        f'[opcua]\nendpoint = "opc.tcp://127.0.0.1:4840/"\n{tags}[zenoh]\n'
    )
    return OpcUaBridge(load_site(tmp_path / "site.toml"))


def report(bridge: OpcUaBridge, at: float, value: float, code: int = ua.StatusCodes.Good) -> None:
    stamp = datetime.fromtimestamp(at, UTC)
    dv = ua.DataValue(
        ua.Variant(value, ua.VariantType.Double),
        StatusCode=ua.StatusCode(code),
        SourceTimestamp=stamp,
        ServerTimestamp=stamp,
    )
    bridge._take(NODE, value, dv)


def test_a_value_holds_until_the_next_report_even_when_that_report_came_first(
    bridge: OpcUaBridge,
) -> None:
    k = TAGS.index("Y0_SP")
    t0 = time.time() - 100 * SAMPLE_S
    report(bridge, t0, 50.0)  # a constant set-point: reported once
    cutoff = t0 + 40 * SAMPLE_S  # far beyond max_hold_s after its stamp
    assert bridge.value_at(k, cutoff) == 50.0
    report(bridge, cutoff + 0.1 * SAMPLE_S, 55.0)  # the move, just after the cut-off
    assert bridge.value_at(k, cutoff) == 50.0, "the old value was the tag's value then"
    assert bridge.value_at(k, cutoff + SAMPLE_S) == 55.0
    assert bridge.value_at(k, t0 - SAMPLE_S) is None, "nothing before the first report"


def test_a_doubted_report_holds_the_good_value_for_max_hold_then_gaps(
    bridge: OpcUaBridge,
) -> None:
    k = TAGS.index("Y0_SP")
    t0 = time.time() - 100 * SAMPLE_S
    report(bridge, t0, 50.0)
    report(bridge, t0 + 10 * SAMPLE_S, 0.0, ua.StatusCodes.BadSensorFailure)
    report(bridge, t0 + 11 * SAMPLE_S, 0.0, ua.StatusCodes.UncertainLastUsableValue)
    bad = t0 + 10 * SAMPLE_S
    assert bridge.value_at(k, bad - 0.5 * SAMPLE_S) == 50.0
    assert bridge.value_at(k, bad + MAX_HOLD_S - 0.01 * SAMPLE_S) == 50.0  # stamps: to 1 us
    assert bridge.value_at(k, bad + MAX_HOLD_S + 0.5 * SAMPLE_S) is None
    report(bridge, t0 + 20 * SAMPLE_S, 51.0)
    assert bridge.value_at(k, bad + MAX_HOLD_S + 0.5 * SAMPLE_S) is None, "still a gap"
    assert bridge.value_at(k, t0 + 20.5 * SAMPLE_S) == 51.0
    assert (bridge.counts["bad"], bridge.counts["uncertain"]) == (1, 1)


def test_no_value_holds_across_a_dropped_connection(bridge: OpcUaBridge) -> None:
    k = TAGS.index("Y0_SP")
    t0 = time.time() - 100 * SAMPLE_S
    report(bridge, t0, 50.0)
    asyncio.run(bridge.connection_lost(ConnectionError("test")))
    lost = bridge.clock()
    assert bridge.value_at(k, t0 + SAMPLE_S) == 50.0, "before the drop it held"
    assert bridge.value_at(k, lost + 0.1 * SAMPLE_S) is None
    # the server's first report after the reconnect carries the value's old stamp
    report(bridge, t0, 50.0)
    assert bridge.value_at(k, lost + 0.1 * SAMPLE_S) == 50.0, "reported again at the reconnect"


def test_a_grid_point_is_cut_once_the_server_has_reported_past_it(bridge: OpcUaBridge) -> None:
    """The server is late: nothing stamped after the cut-off has come, so the grid point
    waits; the late report (stamped before the cut-off) and one after it arrive, and it
    is cut with the late value, not the stale one."""
    cutoff = time.time() - 10 * SAMPLE_S
    report(bridge, cutoff - 5 * SAMPLE_S, 50.0)

    async def late_server() -> float | None:
        waiting = asyncio.create_task(bridge._server_past(cutoff))
        await asyncio.sleep(0.05)
        assert not waiting.done(), "cut before the server reported past the cut-off"
        report(bridge, cutoff - 0.3 * SAMPLE_S, 51.0)  # the late row
        await asyncio.sleep(0.05)
        assert not waiting.done()
        report(bridge, cutoff + 0.7 * SAMPLE_S, 52.0)  # the row after: the server is past
        await asyncio.wait_for(waiting, 30.0)
        return bridge.value_at(TAGS.index("Y0_SP"), cutoff)

    assert asyncio.run(late_server()) == 51.0
    assert bridge.counts["waits_timed_out"] == 0
