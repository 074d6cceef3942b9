"""The batched row key: its layout, its checks, its ring write, and ``mpm sim --row-key``.

A row put (:mod:`monitor.wire.rows`) is validated as one payload and written into the
ring cell by cell with the per-signal rules (:func:`monitor.runtime.row_streams.offer_rows`):
the tests compare that write with offering every cell one by one, feed the daemon's
ingest hostile row puts from a separate process, and read what ``mpm sim --row-key``
publishes against the offline closed loop.
"""

from __future__ import annotations

import json
import queue
import struct
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from monitor.config import Config
from monitor.runtime.health import Faults
from monitor.runtime.ingest import Ingest
from monitor.runtime.registry import PlantRegistry
from monitor.runtime.row_streams import offer_rows
from monitor.runtime.streams import PlantStreams, signal_names
from monitor.wire import rows as wr
from monitor.wire.schema import PayloadError
from monitor.wire.transport import keys, open_session
from sim.model import CV_NAMES, MV_NAMES, paper_model
from sim.model_messages import model_message_from_matrix
from sim.operating_point import PAPER_OPERATING_POINT as OP
from tests.live_helpers import hub
from tests.run_seeds import run_seed
from tests.sim_process import SimProcess, offline_run
from tests.zenoh_helpers import free_endpoint, peer, wait_for

T = paper_model().sample_time_h
SIGNALS = signal_names(MV_NAMES, CV_NAMES)
BOUNDS = wr.plausible_bounds(SIGNALS)
ROW = [442.0, 100.0, 267.0, 0.8, 0.45, 30.0, 0.8, 0.45, 30.0]


def _reason(payload: bytes, bounds: tuple[np.ndarray, np.ndarray] | None = BOUNDS) -> str:
    with pytest.raises(PayloadError) as err:
        wr.decode_rows(payload, bounds)
    return err.value.reason


def test_rows_round_trip_with_gaps() -> None:
    rng = np.random.default_rng([run_seed(), 1])
    values = np.tile(ROW, (37, 1)) * rng.uniform(0.5, 1.0, size=(37, 9))
    values[rng.random(values.shape) < 0.1] = np.nan  # not sent
    block = wr.decode_rows(wr.encode_rows(1200, 1200 * T, values), BOUNDS)
    assert (block.first_seq, block.t_h) == (1200, 1200 * T)
    np.testing.assert_array_equal(block.values, values)
    assert len(wr.encode_rows(0, 0.0, values)) == wr.HEADER.size + values.size * 8


def test_each_refusal_has_its_reason() -> None:
    good = wr.encode_rows(5, 5 * T, [ROW, ROW])
    head = wr.HEADER.size
    assert _reason(good[:10]) == "malformed"  # shorter than the header
    assert _reason(b"XXXX" + good[4:]) == "malformed"  # magic
    assert _reason(good[:-3]) == "malformed"  # not whole rows
    assert _reason(good[:head]) == "malformed"  # no row
    assert _reason(wr.encode_rows(5, 5 * T, [ROW[:8]])) == "malformed"  # 8 columns, plant 9
    assert _reason(struct.pack("<4sHHqd", wr.MAGIC, 2, 9, 5, 5 * T) + good[head:]) == "schema"
    assert _reason(good[:6] + struct.pack("<H", 0) + good[8:]) == "malformed"  # 0 columns
    assert _reason(b"\0" * (wr.MAX_ROWS_BYTES + 1)) == "oversized"
    inf = good[: head + 8] + struct.pack("<d", float("inf")) + good[head + 16 :]
    assert _reason(inf) == "non_finite"
    assert _reason(inf, None) == "non_finite"
    nan_t = struct.pack("<4sHHqd", wr.MAGIC, 1, 9, 5, float("nan")) + good[head:]
    assert _reason(nan_t) == "non_finite"
    assert _reason(struct.pack("<4sHHqd", wr.MAGIC, 1, 9, -1, 0.0) + good[head:]) == "out_of_range"
    load = ROW.copy()
    load[4] = 1.5  # LOAD is a fraction
    assert _reason(wr.encode_rows(5, 5 * T, [ROW, load]), BOUNDS) == "out_of_range"
    assert wr.decode_rows(wr.encode_rows(5, 5 * T, [ROW, load]), None).values[1, 4] == 1.5
    with pytest.raises(PayloadError):  # the encoder refuses what a consumer would
        wr.encode_rows(5, 5 * T, [[float("inf")] * 9])


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=400), cut=st.integers(0, 400), flip=st.integers(0, 255))
def test_any_bytes_decode_or_refuse_with_a_reason(data: bytes, cut: int, flip: int) -> None:
    good = wr.encode_rows(7, 7 * T, [ROW] * 3)
    mutated = bytearray(good[:cut] + data[: len(good) - cut])
    if mutated:
        mutated[cut % len(mutated)] ^= flip
    for payload in (data, bytes(mutated)):
        try:
            block = wr.decode_rows(payload, BOUNDS)
        except PayloadError as err:
            assert err.reason in ("malformed", "schema", "oversized", "non_finite", "out_of_range")
            continue
        assert block.values.shape[1] == 9 and not np.isinf(block.values).any()


def _streams(capacity: int = 400) -> PlantStreams:
    s = PlantStreams(SIGNALS, capacity, T, reorder=6, max_ahead=360)
    s.start(0)
    return s


@pytest.mark.parametrize("draw", range(3))
def test_a_row_put_is_written_as_its_cells_one_by_one(draw: int) -> None:
    """Blocks with gaps, duplicates, conflicts and late rows: the ring and every counter
    equal those of offering each sent cell in row-major order."""
    rng = np.random.default_rng([run_seed(), draw])
    blocks, one = _streams(), _streams()
    truth = np.tile(ROW, (3000, 1)) * rng.uniform(0.5, 1.0, size=(3000, 9))
    head = -1
    for _ in range(120):
        first = int(rng.integers(max(head - 30, 0), head + 5))  # overlaps, gaps, ahead
        n = int(rng.integers(1, 40))
        values = truth[first : first + n].copy()
        values[rng.random(values.shape) < 0.15] = np.nan
        values[rng.random(values.shape) < 0.05] *= 1.1  # conflicts where held
        offer_rows(blocks, wr.RowBlock(first, first * T, values))
        for k, j in np.argwhere(~np.isnan(values)):
            one.offer(SIGNALS[j], first + int(k), (first + int(k)) * T, float(values[k, j]))
        head = max(head, first + n - 1)
        if rng.random() < 0.5:
            blocks.seal()
            one.seal()
        np.testing.assert_array_equal(blocks.values, one.values)
        np.testing.assert_array_equal(blocks.slot_seq, one.slot_seq)
        assert (blocks.head, blocks.sealed, blocks.accepted) == (one.head, one.sealed, one.accepted)
        assert blocks.drops == one.drops
        assert list(blocks.conflict_log) == list(one.conflict_log)
    for reason in ("late", "duplicate", "conflict"):
        assert blocks.drops[reason] > 0, reason  # every rule was exercised


def test_a_misplaced_block_is_refused_once() -> None:
    s = _streams()
    offer_rows(s, wr.RowBlock(10, 11 * T, np.array([ROW])))
    offer_rows(s, wr.RowBlock(1000, 1000 * T, np.array([ROW] * 5)))
    assert (s.drops["out_of_order"], s.drops["future"], s.accepted) == (1, 1, 0)
    offer_rows(s, wr.RowBlock(0, 0.0, np.tile(ROW, (1000, 1))))  # longer than the ring
    assert s.accepted == 400 * 9 and s.drops["late"] == 600 * 9


ATTACKER = r"""
import struct, sys, time, zenoh
from monitor.wire import rows as wr
from monitor.wire.transport import ZenohSettings, open_session
T = 10.0 / 3600.0
row = [442.0, 100.0, 267.0, 0.8, 0.45, 30.0, 0.8, 0.45, 30.0]
good = wr.encode_rows(0, 0.0, [row] * 50)
bad = {
    "malformed": [b"", b"MPMR", b"XXXX" + good[4:], good[:-1], wr.encode_rows(9, 9 * T, [row[:8]])],
    "schema": [good[:4] + struct.pack("<H", 9) + good[6:]],
    "oversized": [b"\0" * (wr.MAX_ROWS_BYTES + 8)],
    "non_finite": [good[:24] + struct.pack("<d", float("inf")) + good[32:]],
    "out_of_range": [wr.encode_rows(50, 50 * T, [row[:4] + [7.0] + row[5:]])],
}
with open_session(ZenohSettings(connect=(sys.argv[1],))) as s:
    pub = s.declare_publisher("mpm/mill/rows", congestion_control=zenoh.CongestionControl.BLOCK)
    end = time.monotonic() + 60
    while not pub.matching_status.matching:
        if time.monotonic() > end:
            sys.exit("nobody subscribes to mpm/mill/rows")
        time.sleep(0.01)
    pub.put(good)
    for payloads in bad.values():
        for p in payloads:
            pub.put(p)
    pub.put(wr.encode_rows(50, 50 * T, [row] * 50))
    print({k: len(v) for k, v in bad.items()}.__repr__().replace("'", '"'), flush=True)
    sys.stdin.readline()
"""


def test_hostile_row_puts_from_another_process_are_counted_and_dropped(config: Config) -> None:
    endpoint = free_endpoint()
    registry = PlantRegistry(config.monitor)
    faults = Faults()
    ingest = Ingest("mpm", registry, queue.Queue(), faults)
    with open_session(hub(endpoint)) as ours:
        declared = ingest.start(ours, "*")
        plant = registry.get("mill")
        assert plant is not None
        plant.build(model_message_from_matrix(paper_model(), OP, plant="mill"), None, 0)
        plant.replay_pending()
        attacker = subprocess.Popen(
            [sys.executable, "-c", ATTACKER, endpoint],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            assert attacker.stdout is not None
            sent = json.loads(attacker.stdout.readline())  # or "" if it exited: fails here
            streams = plant.streams
            assert streams is not None
            wait_for(lambda: streams.accepted == 100 * 9, what="both good blocks")
            wait_for(lambda: sum(streams.drops.values()) == sum(sent.values()))
            assert {r: streams.drops[r] for r in sent} == sent
            assert faults.ingest == 0
        finally:
            attacker.communicate("\n", timeout=30)
        ingest.stop()
        for obj in declared:
            obj.undeclare()


def test_mpm_sim_row_key_publishes_the_closed_loop_as_rows(config: Config) -> None:
    endpoint = free_endpoint()
    n, seed = 200, 3
    sim = SimProcess(
        "gain-g21", "--speed", "max", "--duration-h", str(n * T), "--seed", str(seed),
        "--listen", endpoint, "--wait-for-subscribers", "--linger", "--row-key",
    )  # fmt: skip
    try:
        sim.wait_event("ready")
        puts: list[tuple[str, bytes]] = []
        k = keys("mpm", "mill")
        with open_session(peer(connect=endpoint)) as session:
            session.declare_subscriber(
                f"{k.root}/**", lambda s: puts.append((str(s.key_expr), s.payload.to_bytes()))
            )
            sim.wait_event("done")
            wait_for(lambda: sum(key.endswith("/rows") for key, _ in puts) >= n, what="n rows")
        rows = [wr.decode_rows(p, BOUNDS) for key, p in puts if key == f"{k.root}/rows"]
        assert not [key for key, _ in puts if key.split("/")[2] in ("mv", "cv", "sp")]
        assert [b.first_seq for b in rows] == list(range(n))
        offline, _ = offline_run("gain-g21", config, n, seed)
        got_rows = np.vstack([b.values for b in rows])
        expected = np.hstack([offline.u, offline.y, offline.r])
        assert np.max(np.abs(got_rows - expected)) <= 1e-12
        assert [b.t_h for b in rows] == offline.t_h.tolist()
    finally:
        sim.kill()
