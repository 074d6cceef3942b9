"""Executed shell sessions in the docs: a Sybil parser for ```console blocks.

A fenced block whose info string is ``console`` is a terminal session: lines starting
with ``$ `` are commands (a trailing ``\\`` continues one on the next line), the lines
after one are its expected output (stdout and stderr together, as a terminal shows
them). ``...`` in the expected output matches any text, within a line or across
lines, so ids, times, paths and figures that change from run to run are written as
``...``. A command with no expected lines is only required to succeed; every command
must exit 0 (a session that shows a failure writes ``cmd; echo "exit $?"``). A command
ending in ``&`` runs in the background (its output goes to ``bg-N.log`` in the
session's directory) until the document ends. Blocks marked ``sh``, ``text`` or
anything else are not run.

Each document runs in a directory of its own, with its own data directory (so the
default state dir is fresh), its own local Zenoh bus and this checkout's ``mpm`` first
on the PATH; the documents' background processes are stopped at the end.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sybil import Example
from sybil.parsers.markdown import CodeBlockParser

__all__ = ["ConsoleParser", "Step", "matches", "parse_session", "session_setup", "teardown"]

COMMAND_TIMEOUT_S = 180.0
"""A hang detector for one foreground command (a demo or a study takes seconds)."""


@dataclass(frozen=True)
class Step:
    """One ``$`` command and the output expected of it (``None``: not checked)."""

    command: str
    expected: str | None


def parse_session(source: str) -> list[Step]:
    """The commands of a console block, each with its expected output."""
    steps: list[Step] = []
    command: list[str] = []
    output: list[str] = []

    def close() -> None:
        if command:
            text = "\n".join(output).rstrip()
            steps.append(Step(" ".join(command), text if output else None))

    lines = source.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("$ "):
            close()
            command, output = [line[2:].rstrip()], []
            while command[-1].endswith("\\") and i + 1 < len(lines):
                i += 1
                command[-1] = command[-1][:-1].rstrip()
                command.append(lines[i].strip())
        elif command:
            output.append(line.rstrip())
        i += 1
    close()
    return steps


def matches(expected: str, actual: str) -> bool:
    """Whether ``actual`` is ``expected`` with each ``...`` standing for any text."""
    pattern = ".*?".join(re.escape(part) for part in expected.split("..."))
    text = "\n".join(line.rstrip() for line in actual.strip("\n").splitlines())
    return re.fullmatch(pattern, text, flags=re.DOTALL) is not None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def session_setup(namespace: dict[str, Any], workdir: Path) -> None:
    """A fresh directory, data dir and local bus for one document's sessions."""
    workdir.mkdir(parents=True, exist_ok=True)
    bin_dir = str(Path(sys.executable).parent)
    namespace["cwd"] = workdir
    namespace["background"] = []
    namespace["env"] = {
        **os.environ,
        "PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}",
        "XDG_DATA_HOME": str(workdir / "data"),
        "MPM_ZENOH_LOCAL_PORT": str(_free_port()),
        "OPENBLAS_NUM_THREADS": "1",
        "OMP_NUM_THREADS": "1",
        "COLUMNS": "100",
    }


def teardown(namespace: dict[str, Any]) -> None:
    """Stop the document's background commands (SIGTERM to their groups, then SIGKILL)."""
    procs: list[subprocess.Popen[bytes]] = namespace.get("background", [])
    for proc in procs:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
    for proc in procs:
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


def _run(step: Step, namespace: dict[str, Any]) -> str | None:
    cwd, env = namespace["cwd"], namespace["env"]
    if step.command.endswith("&"):
        n = len(namespace["background"])
        with open(cwd / f"bg-{n}.log", "wb") as log:
            proc = subprocess.Popen(
                ["bash", "-c", step.command[:-1]],
                cwd=cwd,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        namespace["background"].append(proc)
        return None
    proc = subprocess.Popen(
        ["bash", "-c", step.command],
        cwd=cwd,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        out, _ = proc.communicate(timeout=COMMAND_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        return f"$ {step.command}\nno exit within {COMMAND_TIMEOUT_S:g} s; output:\n{out}"
    if proc.returncode != 0:
        return f"$ {step.command}\nexit {proc.returncode}; output:\n{out}"
    if step.expected is not None and not matches(step.expected, out):
        return f"$ {step.command}\nexpected:\n{step.expected}\ngot:\n{out}"
    return None


def evaluate(example: Example) -> str | None:
    """Run a console block's commands in order; the first mismatch is the failure."""
    for step in example.parsed:
        failure = _run(step, example.namespace)
        if failure is not None:
            return f"{example.path}, line {example.line}:\n{failure}"
    return None


class ConsoleParser(CodeBlockParser):
    """```console blocks, parsed into :class:`Step` lists and run by :func:`evaluate`."""

    language = "console"

    def __init__(self) -> None:
        super().__init__("console", evaluate)

    def __call__(self, document: Any) -> Any:
        for region in super().__call__(document):
            region.parsed = parse_session(str(region.parsed))
            yield region
