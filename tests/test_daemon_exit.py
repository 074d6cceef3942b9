"""A process that embeds the daemon exits cleanly while an analysis is still running.

A daemon thread still in native code when the interpreter shuts down is ended by
unwinding its stack, which aborts the process when the stack holds C++ frames
(``terminate called without an active exception``: scipy's FFT, which the
``sensitivity`` detector's onset search uses). ``Daemon.join`` after the session is
closed lets such work finish first. Each run is a real process with a real Zenoh
session on loopback.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

from tests.zenoh_helpers import free_endpoint

SCRIPT = textwrap.dedent(
    """
    import sys, threading, time
    import numpy as np
    from scipy import signal
    from monitor.config import load_config
    from monitor.runtime.daemon import Daemon
    from monitor.store.database import Store
    from monitor.wire.transport import ZenohSettings, open_session

    endpoint, state = sys.argv[1], sys.argv[2]
    session = open_session(ZenohSettings(listen=(endpoint,)))
    store = Store(state)
    daemon = Daemon(session, load_config(), store)
    daemon.start()
    started = threading.Event()
    a = np.random.default_rng(0).standard_normal((2000, 8))
    b = np.ones((2000, 1))

    def busy() -> None:  # stands in for an analysis: FFT correlations, GIL released
        started.set()
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            signal.fftconvolve(a, b, axes=0)

    daemon.sealing.worker.submit(busy)
    started.wait(10)
    daemon.close()
    store.close()
    session.close()
    print("joined" if daemon.join() else "threads left")
    """
)

RUNS = 3


def test_an_embedding_process_exits_cleanly_after_join(tmp_path: Path) -> None:
    for run in range(RUNS):
        state = tmp_path / f"state{run}"
        proc = subprocess.run(
            [sys.executable, "-c", SCRIPT, free_endpoint(), str(state)],
            capture_output=True,
            text=True,
            check=False,
            timeout=120,
        )
        assert proc.returncode == 0, (run, proc.returncode, proc.stderr[-2000:])
        assert proc.stdout.strip() == "joined", (run, proc.stdout, proc.stderr[-2000:])
        assert "terminate called" not in proc.stderr
