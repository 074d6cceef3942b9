"""What ``mpm`` prints besides its results: progress, strict JSON, the summary, BLAS threads.

Progress goes to stderr as plain lines (a bar on a terminal); reports are strict JSON
(never NaN); the summary states bound excursions; BLAS runs on one thread unless the
user lifts it.
"""

from __future__ import annotations

import json
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from monitor.output import dumps
from monitor.progress import Progress
from monitor.report import validate_report
from monitor.summary import study_summary
from monitor.threads import ENV_VAR, limit_threads, thread_setting


def test_summary_states_bound_excursions(study: Callable[..., object]) -> None:
    report = study("gain-g21").report  # type: ignore[attr-defined]
    text = study_summary(report)
    over = report["runs"]["mismatch"]["closed_loop"]["cv_violation_max"]["LOAD"]
    assert over > 0 and f"LOAD by {over:.3g} fraction" in text


def test_progress_is_plain_lines_when_not_a_terminal(tmp_path: Path) -> None:
    log = tmp_path / "log"
    with log.open("w") as stream, Progress("job", 2, stream=stream) as bar:
        bar("first")
        bar("second")
    lines = log.read_text().splitlines()
    assert [line.split(" (")[0] for line in lines] == ["job: [1/2] first", "job: [2/2] second"]


def test_strict_json_refuses_nan() -> None:
    with pytest.raises(ValueError):
        dumps({"x": math.nan})


def test_report_validation_refuses_nan(study: Callable[..., object]) -> None:
    report = json.loads(json.dumps(study("nominal").report))  # type: ignore[attr-defined]
    report["runs"]["nominal"]["mv_excursion"]["CFF"] = math.inf
    with pytest.raises(ValueError, match=r"runs\.nominal\.mv_excursion\.CFF"):
        validate_report(report)


def test_thread_setting_defaults_to_one_and_can_be_lifted() -> None:
    assert thread_setting({}) == 1
    assert thread_setting({ENV_VAR: "3"}) == 3
    assert thread_setting({ENV_VAR: "none"}) is None
    assert thread_setting({ENV_VAR: "0"}) is None
    assert thread_setting({"OPENBLAS_NUM_THREADS": "2"}) is None  # the user's own choice
    with pytest.raises(ValueError, match=ENV_VAR):
        thread_setting({ENV_VAR: "many"})


def test_limit_threads_caps_the_loaded_blas() -> None:
    import numpy as np
    from threadpoolctl import threadpool_info, threadpool_limits

    np.ones(3) @ np.ones(3)
    with threadpool_limits(limits=None):  # restored afterwards
        assert limit_threads(1) == 1
        assert {lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"} == {1}


def test_progress_is_a_bar_on_a_terminal() -> None:
    """On a terminal (a pseudo-terminal 100 columns wide here) the stages drive a bar."""
    import fcntl
    import pty
    import struct
    import termios

    script = (
        "from monitor.progress import Progress\n"
        "with Progress('job', 2) as b:\n b('one')\n b('two')\n"
    )
    pid, fd = pty.fork()
    if pid == 0:  # the child: a terminal of known size, then the script
        fcntl.ioctl(1, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 100, 0, 0))
        try:
            os.execv(sys.executable, [sys.executable, "-c", script])
        finally:
            os._exit(127)
    chunks = []
    try:
        while chunk := os.read(fd, 4096):
            chunks.append(chunk)
    except OSError:  # the child closed the terminal
        pass
    finally:
        os.waitpid(pid, 0)
        os.close(fd)
    text = b"".join(chunks).decode()
    assert "job:" in text and "|" in text and "2/2" in text
    assert "job: [1/2]" not in text  # not the plain-line form
