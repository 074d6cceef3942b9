"""The batched ingest path keeps, counts and drops exactly what the one-by-one path does.

:func:`monitor.runtime.batch.write_batch` decodes a FIFO batch in one call and writes
the plainly acceptable samples itself; everything else takes the one-by-one path.
These tests feed two plants the same hostile stream (reordered, duplicated,
conflicting, late, future, misaligned, malformed in many ways, out of range, unknown
keys, payloads shaped to confuse a joined decode), one sample at a time and in
batches of random sizes, sealing both at the same points, and compare the rings and
every counter. A last test runs the daemon's real ingest thread on a Zenoh session.
"""

from __future__ import annotations

import queue
from typing import Any

import numpy as np
import pytest
import zenoh

from monitor.config import Config
from monitor.runtime.batch import BATCH, Route, route_for, write_batch
from monitor.runtime.health import Faults
from monitor.runtime.ingest import Ingest
from monitor.runtime.plant import LivePlant
from monitor.runtime.registry import PlantRegistry
from monitor.runtime.streams import signal_names
from monitor.wire import payload as pl
from monitor.wire.transport import keys, open_session
from sim.model import CV_NAMES, MV_NAMES, paper_model
from sim.model_messages import model_message_from_matrix
from sim.operating_point import PAPER_OPERATING_POINT as OP
from tests.live_helpers import hub
from tests.run_seeds import run_seed
from tests.zenoh_helpers import free_endpoint, peer, wait_for

T = paper_model().sample_time_h
SIGNALS = signal_names(MV_NAMES, CV_NAMES)
VALUES = dict(zip(SIGNALS, (442.0, 100.0, 267.0, 0.8, 0.45, 30.0, 0.8, 0.45, 30.0), strict=True))
GOOD = pl.encode_sample(3, 3 * T, 0.45)
# Payloads that are not one sample each, among them shapes that a joined decode of
# several payloads could misread as whole samples if it did not check the joins.
HOSTILE = [
    b"",
    b" ",
    b"{",
    b"}",
    b"[]",
    b"null",
    b"\n",
    GOOD + b"\n" + GOOD,
    GOOD + b" " + GOOD,
    GOOD[:-1],
    b"," + GOOD,
    GOOD[:20],
    GOOD[20:],
    b'{"schema":2,"seq":3,"t_h":0.008,"value":0.45}',
    b'{"schema":1,"seq":3,"t_h":0.008,"value":1e999}',
    b'{"schema":1,"seq":3,"t_h":0.008,"value":NaN}',
    b'{"schema":1,"seq":-1,"t_h":0.008,"value":0.45}',
    b'{"schema":1,"seq":3,"t_h":-0.001,"value":0.45}',
    b'{"schema":1,"seq":3,"t_h":0.008,"value":0.45,"x":1}',
    b'{"schema":1,"seq":3,"t_h":0.008}',
    b'{"schema":1,"seq":3.5,"t_h":0.008,"value":0.45}',
    b'{"schema":1,"seq":3,"t_h":"0.008","value":0.45}',
    b"{" + b" " * 300 + b'"schema":1,"seq":3,"t_h":0.008,"value":0.45}',
    b"\xff\xfe",
]


def _plant(config: Config, ready: bool = True) -> LivePlant:
    plant = LivePlant("mill", config.monitor)
    if ready:
        plant.build(model_message_from_matrix(paper_model(), OP, plant="mill"), None, 0)
        plant.replay_pending()
    return plant


def _hazard(rng: np.random.Generator, kind: int, n: int, out: list[Any]) -> tuple[str, bytes]:
    """One bad or doubtful sample of ``kind`` (0 to 8) while row ``n`` arrives."""
    sig = SIGNALS[rng.integers(len(SIGNALS))]
    seq = max(n - int(rng.integers(0, 40)), 0)  # sealed rows come back: late or duplicate
    if kind == 0:  # conflicting value for a seq
        return sig, pl.encode_sample(seq, seq * T, VALUES[sig] * 1.5)
    if kind == 1:  # a payload sent before, again (a duplicate or a conflict)
        return sig, out[int(rng.integers(len(out)))][1]
    if kind == 2:  # its time not on its slot
        return sig, pl.encode_sample(seq, (seq + 1) * T, VALUES[sig])
    if kind == 3:  # far ahead
        return sig, pl.encode_sample(n + 5000, (n + 5000) * T, VALUES[sig])
    if kind == 4:  # out of the plausible range
        return sig, pl.encode_sample(n, n * T, 2000.0 if sig == "cv/SLEV" else -1.0)
    if kind == 5:  # not a signal of this plant
        return "cv/XYZ", pl.encode_sample(n, n * T, 1.0)
    if kind == 6:  # a few rows ahead (claims rows before the others arrive)
        return sig, pl.encode_sample(n + 3, (n + 3) * T, VALUES[sig])
    return sig, HOSTILE[int(rng.integers(len(HOSTILE)))]


def _stream(rng: np.random.Generator, rows: int) -> list[tuple[str, bytes]]:
    """(signal, payload) of ``rows`` samples with every hazard mixed in, in arrival order:
    each kind and each hostile payload at least once, then more at random; a value held
    back every 50 rows and sent 200 rows later (late once its row is sealed)."""
    out: list[tuple[str, bytes]] = []
    held: dict[int, tuple[str, bytes]] = {}
    for n in range(rows):
        row = []
        for sig in SIGNALS:
            value = VALUES[sig] * (1.0 + 0.01 * rng.standard_normal())
            row.append((sig, pl.encode_sample(n, n * T, value)))
        rng.shuffle(row)  # type: ignore[arg-type]
        if n % 50 == 7:
            held[n + 200] = row.pop()
        out.extend(row)
        if n in held:
            out.append(held.pop(n))
        if n < 9:
            out.append(_hazard(rng, n, n, out))
        if n < len(HOSTILE):
            out.append((SIGNALS[n % len(SIGNALS)], HOSTILE[n]))
        out.extend(_hazard(rng, int(rng.integers(9)), n, out) for _ in range(rng.poisson(1.5)))
    return out


def _route(plant: LivePlant, signal: str) -> Route:
    kind, name = signal.split("/")
    return route_for(plant, kind, name)


def _state(plant: LivePlant) -> dict[str, Any]:
    s = plant.streams
    if s is None:
        return {"pending": list(plant.pending), "early": dict(plant.early_drops)}
    return {
        "values": s.values.copy(),
        "slots": s.slot_seq.copy(),
        "head": s.head,
        "sealed": s.sealed,
        "accepted": s.accepted,
        "drops": dict(s.drops),
        "conflicts": list(s.conflict_log),
        "early": dict(plant.early_drops),
    }


def _same(a: dict[str, Any], b: dict[str, Any]) -> None:
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], np.ndarray):
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)  # NaN equals NaN
        else:
            assert a[key] == b[key], key


@pytest.mark.parametrize("draw", range(3))
def test_batches_keep_and_count_what_one_by_one_does(config: Config, draw: int) -> None:
    rng = np.random.default_rng([run_seed(), draw])
    items = _stream(rng, 600)
    one, batched = _plant(config), _plant(config)
    i = 0
    while i < len(items):
        size = int(rng.integers(1, 2 * BATCH))
        chunk = items[i : i + size]
        for sig, payload in chunk:
            one.ingest(sig, payload, None)
        write_batch([_route(batched, s) for s, _ in chunk], [p for _, p in chunk])
        i += size
        if rng.random() < 0.5:  # the main loop seals now and then, between batches
            for plant in (one, batched):
                assert plant.streams is not None
                with plant.lock:
                    plant.streams.seal()
        _same(_state(one), _state(batched))
    drops = _state(batched)["drops"]
    # the stream held every hazard: nothing here passes for lack of a case
    for reason in ("malformed", "schema", "oversized", "non_finite", "out_of_range"):
        assert drops.get(reason, 0) > 0, reason
    for reason in ("unknown_key", "out_of_order", "future", "late", "duplicate", "conflict"):
        assert drops.get(reason, 0) > 0, reason
    assert _state(batched)["accepted"] > 0.9 * 600 * len(SIGNALS)


def _sample(n: int, value: float = 0.45) -> bytes:
    return pl.encode_sample(n, n * T, value)


# Batches whose joined bytes a careless joined decode would split into as many samples
# as there are payloads though some are invalid alone (each must be counted as refused);
# the last one's payloads are valid alone (JSON allows the whitespace).
CRAFTED = [
    [_sample(1), _sample(2) + b" " + _sample(3), b" ", _sample(4)],
    [_sample(1), _sample(2) + b"\n" + _sample(3), b"", _sample(4)],
    [_sample(1)[:-1], b"}", _sample(2)],
    [_sample(1) + b"\n", _sample(2)[1:], _sample(3)],
    [_sample(1), _sample(2)[:30], _sample(2)[30:], _sample(3)],
    [b"\n" + _sample(1), _sample(2) + b"\n"],
]


@pytest.mark.parametrize("batch", CRAFTED)
def test_payloads_shaped_to_fool_a_joined_decode_are_refused(
    config: Config, batch: list[bytes]
) -> None:
    one, batched = _plant(config), _plant(config)
    for payload in batch:
        one.ingest("cv/LOAD", payload, None)
    write_batch([_route(batched, "cv/LOAD")] * len(batch), batch)
    _same(_state(one), _state(batched))
    refused = sum(1 for p in batch if _refused(p))  # each payload judged alone
    assert batched.streams is not None
    assert sum(batched.streams.drops.values()) == refused
    assert batched.streams.accepted == len(batch) - refused


def _refused(payload: bytes) -> bool:
    try:
        pl.decode_sample(payload, "LOAD")
    except pl.PayloadError:
        return True
    return False


def test_a_plant_not_ready_keeps_the_batch_aside_in_order(config: Config) -> None:
    rng = np.random.default_rng([run_seed(), 99])
    items = _stream(rng, 50)
    one, batched = _plant(config, ready=False), _plant(config, ready=False)
    for sig, payload in items:
        one.ingest(sig, payload, None)
    write_batch([_route(batched, s) for s, _ in items], [p for _, p in items])
    _same(_state(one), _state(batched))
    assert len(batched.pending) == len(items)
    for plant in (one, batched):  # and the replay after the build agrees too
        plant.build(model_message_from_matrix(paper_model(), OP, plant="mill"), None, 0)
        plant.replay_pending()
    _same(_state(one), _state(batched))


def test_the_ingest_thread_takes_batches_over_zenoh_and_counts_the_bad(config: Config) -> None:
    """The daemon's FIFO drain on a real session: every good value lands, bad ones counted."""
    endpoint = free_endpoint()
    registry = PlantRegistry(config.monitor)
    ingest = Ingest("mpm", registry, queue.Queue(), Faults())
    with open_session(hub(endpoint)) as plant_side, open_session(peer(connect=endpoint)) as ours:
        declared = ingest.start(ours, "*")
        plant = registry.get("mill")
        assert plant is not None
        plant.build(model_message_from_matrix(paper_model(), OP, plant="mill"), None, 0)
        plant.replay_pending()
        k = keys("mpm", "mill")
        pubs = {
            s: plant_side.declare_publisher(
                f"{k.root}/{s}", congestion_control=zenoh.CongestionControl.BLOCK
            )
            for s in SIGNALS
        }
        wait_for(lambda: all(p.matching_status.matching for p in pubs.values()))  # type: ignore[attr-defined]
        rows = 3 * BATCH
        for n in range(rows):  # a burst, so the FIFO holds whole batches
            for s, pub in pubs.items():
                pub.put(pl.encode_sample(n, n * T, VALUES[s]))
            pubs["cv/LOAD"].put(HOSTILE[n % len(HOSTILE)])
        streams = plant.streams
        assert streams is not None
        wait_for(lambda: streams.accepted == rows * len(SIGNALS), what="every good value")
        hostile = sum(streams.drops.values())
        wait_for(lambda: sum(streams.drops.values()) == rows, what="every bad payload counted")
        assert ingest.faults.ingest == 0 and hostile <= rows
        ingest.stop()
        for obj in declared:
            obj.undeclare()
