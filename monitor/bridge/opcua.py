"""``mpm bridge opcua``: an OPC UA server's tags on the plant's Zenoh keys, on the model's grid.

The bridge stands where ``mpm sim`` stands for a plant we do not own: it subscribes to
the site file's nodes (asyncua, reconnecting by itself after a drop), announces the
model of its model file on ``<prefix>/<plant>/model`` (put and queryable, signed with
the controller key of this host), holds the
controller liveliness token, and publishes one sample per signal per grid point.

Grid point ``n`` is at ``t_n = n T`` UTC epoch seconds and its cut-off at ``t_n +
T/2``; its value comes from the tag's newest report stamped no later than the cut-off.
A subscription reports changes only, so a good value holds until the tag's next
report, however old it is (a constant set-point is reported once), and whether or not
that next report has reached the bridge when the grid point is cut. A bad or uncertain
report is counted and dropped, never published: the good value before it is held for
at most ``max_hold_s`` after it, then the tag is a gap until its next good value. When
the connection drops no value from before the drop holds across it, and nothing is
published for a tag until its next report after the reconnect: an outage is a gap in
the stream, never a run of invented samples. Source timestamps are clamped to ``[last
stamp, now + T/2]`` so a fast device clock cannot hide values.

The bridge cuts a grid point once some report stamped after its cut-off has come (the
server has then reported everything before it; a busy server's notifications arrive
late), or ``max_wait_s`` after the cut-off. A bridge that runs late (a busy host)
publishes the grid points it missed on catching up, with the values their cut-offs
had, as far back as the last ``HISTORY`` reports of each tag reach.

Plant time is wall time on a live plant (``clock_rate = 1``, the default). A server
replaying a recorded run N times faster than it ran is bridged with ``clock_rate = N``
and ``clock_origin_s``, the wall time at which the run's clock reads 0: plant time is
then ``(wall - origin) N`` (without an origin, it runs N times as fast from the
bridge's start). Every timestamp, the server's and the bridge's own, is mapped alike.
"""

from __future__ import annotations

import asyncio
import bisect
import json
import logging
import math
import secrets
import signal
import sys
import time
from collections import Counter
from typing import Any, TextIO

import zenoh

from monitor.bridge.site import Site
from monitor.operations.keys import signer_for
from monitor.wire.payload import encode_model, encode_sample
from monitor.wire.signing import seal
from monitor.wire.transport import keys, open_session, stream_publisher
from sim.model_messages import model_message_from_matrix

__all__ = ["OpcUaBridge"]

JSON = zenoh.Encoding.APPLICATION_JSON
HISTORY = 1024
"""Recent reports kept per tag: how far back a late grid loop can still cut grid points."""
DOUBTED = math.nan
"""The value recorded for a bad or uncertain report."""
LOST = math.inf
"""The value recorded when the connection drops: nothing before it holds across it."""


class OpcUaBridge:
    """One OPC UA client session feeding one plant's Zenoh keys."""

    def __init__(self, site: Site, *, out: TextIO = sys.stdout) -> None:
        self.site = site
        self.out = out
        self.T = site.model.model.sample_time_h * 3600.0
        self.rate = site.clock_rate
        start = math.floor(time.time() / self.T) * self.T
        # plant time = zero + (wall - origin) * rate
        self.origin = start if site.clock_origin_s is None else site.clock_origin_s
        self.zero = start if site.clock_origin_s is None else 0.0
        self.by_node = {t.node: k for k, t in enumerate(site.tags)}
        # each tag's latest reports, oldest first: plant times and values (DOUBTED for a
        # bad or uncertain one, LOST for a dropped connection)
        self.stamps: list[list[float]] = [[] for _ in site.tags]
        self.values: list[list[float]] = [[] for _ in site.tags]
        self.counts: Counter[str] = Counter()
        self.stop = asyncio.Event()
        # the newest stamp of any report: the server's clock as the bridge has seen it
        self.newest = -math.inf
        self.awaiting = math.inf  # a cut-off the grid waits for the server to pass
        self.passed = asyncio.Event()

    def emit(self, event: str, **fields: Any) -> None:
        """One JSON line on stdout (flushed: orchestrators and tests wait on them)."""
        self.out.write(json.dumps({"event": event, **fields}) + "\n")
        self.out.flush()

    # -- OPC UA side (asyncua calls these; keep them quick and never raise) ---------------
    def datachange_notification(self, node: Any, val: Any, data: Any) -> None:
        try:
            self._take(node.nodeid.to_string(), val, data.monitored_item.Value)
        except Exception:  # asyncua would log and swallow it; count it instead
            self.counts["handler_errors"] += 1

    def _take(self, node: str, val: Any, dv: Any) -> None:
        k = self.by_node.get(node)
        if k is None:
            self.counts["unknown_node"] += 1
            return
        status = dv.StatusCode
        if not status.is_good():
            self.counts["bad" if status.is_bad() else "uncertain"] += 1
            self._record(k, dv, DOUBTED)
            return
        if isinstance(val, bool) or not isinstance(val, int | float) or not math.isfinite(val):
            self.counts["not_a_number"] += 1
            return
        tag = self.site.tags[k]
        self._record(k, dv, tag.scale * float(val) + tag.offset)
        self.counts["good"] += 1

    def _record(self, k: int, dv: Any, value: float) -> None:
        """Keep a report of tag ``k`` at its stamp (clamped to ``[last stamp, now + T/2]``)."""
        stamp = None if dv is None else (dv.SourceTimestamp or dv.ServerTimestamp)
        now = self.clock()
        ts = self.plant_time(stamp.timestamp()) if stamp is not None else now
        stamps, values = self.stamps[k], self.values[k]
        lo = stamps[-1] if stamps else -math.inf
        stamps.append(min(max(ts, lo), now + self.T / 2))
        values.append(value)
        if value != LOST and stamps[-1] > self.newest:
            self.newest = stamps[-1]
            if self.newest > self.awaiting:
                self.passed.set()
        if len(stamps) > 2 * HISTORY:  # trimmed in blocks: amortised O(1) a report
            del stamps[:HISTORY], values[:HISTORY]

    def plant_time(self, wall: float) -> float:
        """The plant time (epoch s) of wall time ``wall`` (epoch s)."""
        return self.zero + (wall - self.origin) * self.rate

    def clock(self) -> float:
        """Plant time now, epoch s."""
        return self.plant_time(time.time())

    def status_change_notification(self, status: Any) -> None:
        self.counts["status_changes"] += 1

    async def connection_lost(self, exc: Exception) -> None:
        """Mark every tag lost: no value from before the drop holds across it."""
        for k in range(len(self.site.tags)):
            self._record(k, None, LOST)
        self.counts["outages"] += 1
        self.emit("opcua_lost", reason=repr(exc), outages=self.counts["outages"])

    def value_at(self, k: int, cutoff: float) -> float | None:
        """Tag ``k``'s value for the grid point whose cut-off is ``cutoff``, if any.

        The newest report at or before ``cutoff`` decides: a good one is the value (it
        held until the next report); a doubted one lets the good value before it hold
        for ``max_hold_s`` after it.
        """
        stamps, values = self.stamps[k], self.values[k]
        doubted_at = None
        for i in range(bisect.bisect_right(stamps, cutoff) - 1, -1, -1):
            ts, value = stamps[i], values[i]
            if value == LOST:
                return None
            if value != value:  # DOUBTED: the first of a run decides how long to hold
                doubted_at = ts
                continue
            if doubted_at is None or cutoff - doubted_at <= self.site.max_hold_s:
                return value
            return None
        return None

    # -- main ------------------------------------------------------------------------------
    def run(self) -> int:
        """Run until SIGINT/SIGTERM; returns the exit code."""
        logging.getLogger("asyncua").setLevel(logging.ERROR)
        return asyncio.run(self._main())

    async def _main(self) -> int:
        loop = asyncio.get_running_loop()
        for s in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(s, self.stop.set)
        site = self.site
        k = keys(site.zenoh.prefix, site.plant)
        model = site.model
        assert model.operating_point is not None
        signer = signer_for(site.zenoh, "controller")
        message = model_message_from_matrix(
            model.model, model.operating_point, plant=site.plant, run_id=secrets.token_hex(8)
        )
        model_bytes = seal("model", encode_model(message), signer)
        with open_session(site.zenoh) as session:

            def publisher(key: str) -> zenoh.Publisher:
                return stream_publisher(session, key)

            def answer_model(query: zenoh.Query) -> None:
                with query:
                    query.reply(k.model, model_bytes, encoding=JSON)

            pubs = [publisher(k.signal(t.kind, t.name)) for t in site.tags]
            model_pub = publisher(k.model)
            queryable = session.declare_queryable(k.model, answer_model, complete=True)
            token = session.liveliness().declare_token(k.alive_controller)
            model_pub.put(model_bytes, timestamp=session.new_timestamp())
            try:
                client_task = asyncio.create_task(self._client())
                self.emit(
                    "ready",
                    plant=site.plant,
                    sample_time_s=self.T,
                    tags=len(site.tags),
                    controller_key=signer.key_id,
                )
                await self._grid(pubs, session)
                client_task.cancel()
                await asyncio.gather(client_task, return_exceptions=True)
            finally:
                token.undeclare()
                queryable.undeclare()
        self.emit("stopped", **self.counts)
        return 0

    async def _client(self) -> None:
        from asyncua import Client
        from asyncua.ua.uaerrors import UaError

        o = self.site.opcua
        while not self.stop.is_set():
            client = Client(
                o.endpoint,
                timeout=o.timeout_s,
                watchdog_intervall=1.0,
                auto_reconnect=True,
                reconnect_max_delay=2.0,
            )
            client.connection_lost_callback = self.connection_lost
            client.application_uri = o.application_uri
            if o.security != "None":
                assert o.certificate and o.private_key
                fields = [*o.security.split(","), o.certificate, o.private_key]
                if o.server_certificate:
                    fields.append(o.server_certificate)
                await client.set_security_string(",".join(fields))
            if o.user is not None:
                client.set_user(o.user)
                client.set_password(o.password or "")
            try:
                async with client:
                    sub = await client.create_subscription(o.publishing_interval_ms, self)
                    nodes = [client.get_node(t.node) for t in self.site.tags]
                    await sub.subscribe_data_change(nodes, queuesize=o.queue_size)
                    self.emit("opcua_connected", endpoint=o.endpoint, security=o.security)
                    await self.stop.wait()
            except (TimeoutError, OSError, ConnectionError, UaError) as err:
                # The connect failed (refused, untrusted certificate, ...); later drops are the
                # supervisor's. Retry.
                self.counts["connect_failures"] += 1
                self.emit("opcua_unreachable", reason=repr(err))
                await asyncio.sleep(1.0)

    async def _server_past(self, cutoff: float) -> None:
        """Wait, at most ``max_wait_s`` past ``cutoff``, until a report stamped after it
        arrives: the server has then reported everything up to the cut-off (a busy
        server's notifications come late, and the grid point would hold stale values)."""
        remaining = (cutoff + self.site.max_wait_s - self.clock()) / self.rate
        if self.newest > cutoff or remaining <= 0:
            return
        self.awaiting = cutoff
        self.passed.clear()
        waits = [asyncio.ensure_future(e.wait()) for e in (self.passed, self.stop)]
        try:
            done, _ = await asyncio.wait(waits, timeout=remaining, return_when="FIRST_COMPLETED")
            if not done:
                self.counts["waits_timed_out"] += 1
        finally:
            self.awaiting = math.inf
            for w in waits:
                w.cancel()

    async def _grid(self, pubs: list[zenoh.Publisher], session: zenoh.Session) -> None:
        T = self.T
        n = math.floor(self.clock() / T) + 1
        while not self.stop.is_set():
            cutoff = n * T + T / 2
            try:
                wait_s = max(0.0, (cutoff - self.clock()) / self.rate)
                await asyncio.wait_for(self.stop.wait(), wait_s)
                return
            except TimeoutError:
                pass
            await self._server_past(cutoff)
            ts = session.new_timestamp()
            t_h = n * T / 3600.0
            for k, pub in enumerate(pubs):
                value = self.value_at(k, cutoff)
                if value is None:
                    self.counts["gaps"] += 1
                    continue
                pub.put(encode_sample(n, t_h, value), timestamp=ts)
                self.counts["published"] += 1
            # A late loop catches up on every grid point its history still covers (each
            # point's value is decided by its stamps, not by when it is cut) and skips
            # older ones, counted.
            oldest = math.floor(self.clock() / T) - HISTORY
            if n + 1 < oldest:
                self.counts["grid_skipped"] += oldest - n - 1
            n = max(n + 1, oldest)
