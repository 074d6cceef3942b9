"""A signal that lands while the daemon's main loop waits for an event must not hang it.

The CLI's SIGTERM handler runs in the main thread, which spends its idle time in a 20 ms
timed wait on the daemon's event queue. On CPython 3.11 a ``queue.SimpleQueue`` wait
whose deadline passes while a signal handler runs never returns; on a loaded machine
``mpm demo`` then SIGKILLed its monitor and truncated the recording. Here a slow handler
(50 ms, so the deadline always passes) interrupts the idle loop several times; the loop
must still see ``should_exit`` within a bound. A watchdog rescues a hung loop with an
event so that the test fails instead of hanging.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

from monitor.runtime.daemon import Daemon
from monitor.store.database import Store
from monitor.wire.transport import open_session
from tests.zenoh_helpers import free_endpoint, peer

SIGNALS = 5
HANDLER_S = 0.05  # longer than the loop's 20 ms wait


def test_the_main_loop_stops_after_slow_signal_handlers(tmp_path: Path, config: Any) -> None:
    handled: list[float] = []

    def slow_handler(signum: int, frame: Any) -> None:
        t0 = time.monotonic()
        while time.monotonic() - t0 < HANDLER_S:
            pass
        handled.append(t0)

    stop, returned, rescued = threading.Event(), threading.Event(), threading.Event()
    previous = signal.signal(signal.SIGUSR1, slow_handler)
    session = open_session(peer(listen=free_endpoint()))
    store = Store(tmp_path)
    daemon = Daemon(session, config, store)

    def kick() -> None:
        for _ in range(SIGNALS):
            time.sleep(0.1)
            os.kill(os.getpid(), signal.SIGUSR1)
        time.sleep(0.2)
        stop.set()
        if not returned.wait(5.0):
            rescued.set()
            daemon.events.put(("rescue", ""))  # wakes a hung wait, so the test can fail

    kicker = threading.Thread(target=kick, daemon=True)
    try:
        daemon.start()
        kicker.start()
        daemon.run(stop)  # in the main thread, where Python runs signal handlers
        returned.set()
    finally:
        kicker.join(10)
        signal.signal(signal.SIGUSR1, previous)
        daemon.close()
        store.close()
        session.close()
        assert daemon.join(), "a daemon thread outlived the closed session"
    assert len(handled) == SIGNALS
    assert not rescued.is_set(), "the main loop hung in its event wait after a signal"
