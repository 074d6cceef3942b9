"""The publisher process of the ingest reference: N plants' samples as fast as taken.

``python -m monitor.bench.ingest_feed ENDPOINT PLANTS ROWS MODE [ROWS_PER_PUT]``
connects to ``ENDPOINT`` and serves plants ``b000``, ``b001``, ... like a controller
and historian (signed model, liveliness token, an empty history), then publishes
``ROWS`` plant samples of every plant, row by row across plants, reliable and
blocking: ``MODE`` ``values`` puts one value per put on the nine per-signal keys,
``rows`` puts ``ROWS_PER_PUT`` rows per put on the plant's batched row key. Payloads
are encoded beforehand, so the subscriber is what is timed. It prints ``ready`` once
every publisher has a matching subscriber, waits for a line on stdin, publishes,
prints ``sent`` and waits for another line (or end of input) to exit.
"""

from __future__ import annotations

import sys
import time
from typing import Any

import zenoh

from monitor.operations.keys import signer_for
from monitor.runtime.streams import signal_names
from monitor.wire import payload as pl
from monitor.wire.rows import encode_rows
from monitor.wire.signing import seal
from monitor.wire.transport import ZenohSettings, keys, open_session
from sim.model import CV_NAMES, MV_NAMES, paper_model
from sim.model_messages import model_message_from_matrix
from sim.operating_point import PAPER_OPERATING_POINT as OP

__all__ = ["ROW_VALUES", "main", "plant_ids"]

ROW_VALUES = (442.0, 100.0, 267.0, 0.8, 0.45, 30.0, 0.8, 0.45, 30.0)
"""One row of the mill's nine signals (MVs, CVs, set-points) at its operating point."""


def plant_ids(plants: int) -> list[str]:
    """The ids the feed publishes under."""
    return [f"b{i:03d}" for i in range(plants)]


def main(argv: list[str]) -> int:
    endpoint, plants, rows, mode = argv[0], int(argv[1]), int(argv[2]), argv[3]
    per_put = int(argv[4]) if len(argv) > 4 else 1
    T = paper_model().sample_time_h
    signer = signer_for(ZenohSettings(), "controller")
    ids = plant_ids(plants)
    messages = {p: model_message_from_matrix(paper_model(), OP, plant=p) for p in ids}
    models = {p: seal("model", pl.encode_model(m), signer) for p, m in messages.items()}
    histories = {
        p: seal("history", pl.encode_history(_empty_history(m, T)), signer)
        for p, m in messages.items()
    }

    def reply(query: zenoh.Query, table: dict[str, bytes]) -> None:
        plant = str(query.key_expr).split("/")[1]
        if plant in table:
            query.reply(query.key_expr, table[plant])

    with open_session(ZenohSettings(connect=(endpoint,))) as s:

        def declare(key: str) -> zenoh.Publisher:
            return s.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)

        held = [
            s.declare_queryable("mpm/*/model", lambda q: reply(q, models)),
            s.declare_queryable("mpm/*/history", lambda q: reply(q, histories)),
            *(s.liveliness().declare_token(keys("mpm", p).alive_controller) for p in ids),
        ]
        if mode == "values":
            sigs = signal_names(MV_NAMES, CV_NAMES)
            pubs = [[declare(f"{keys('mpm', p).root}/{g}") for g in sigs] for p in ids]
            pre = [[pl.encode_sample(i, i * T, v) for v in ROW_VALUES] for i in range(rows)]
        else:
            pubs = [[declare(f"{keys('mpm', p).root}/rows")] for p in ids]
            pre = [
                [encode_rows(i, i * T, [ROW_VALUES] * min(per_put, rows - i))]
                for i in range(0, rows, per_put)
            ]
        end = time.monotonic() + 30
        while not all(_matched(p) for group in pubs for p in group):
            if time.monotonic() > end:
                sys.stderr.write("no subscriber\n")
                return 1
            time.sleep(0.01)
        for p in ids:
            s.put(keys("mpm", p).model, models[p])
        _say("ready")
        sys.stdin.readline()
        for payloads in pre:
            for group in pubs:
                for pub, b in zip(group, payloads, strict=True):
                    pub.put(b)
        _say("sent")
        sys.stdin.readline()
        del held
    return 0


def _matched(pub: zenoh.Publisher) -> bool:
    status: Any = pub.matching_status  # typed as bool in the stubs, an object at run time
    return bool(status.matching)


def _say(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


def _empty_history(model: pl.ModelMessage, T: float) -> pl.HistoryReply:
    return pl.HistoryReply(
        schema=pl.SCHEMA_VERSION, plant=model.plant, seq_from=0, seq_to=0, sample_time_h=T,
        mv={}, cv={}, sp={}, model_versions=[model],
    )  # fmt: skip


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
