"""Helpers for tests of the secured router configurations (not a test module).

They load the shipped ``deploy/zenoh/*.json5`` files, substitute the test's certificate
directory, credentials file, passwords and free ports into a copy, and open router-mode
and client sessions on 127.0.0.1. Waits are bounded and event-driven.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

import zenoh

from monitor.demo.json_lines import JsonLines
from monitor.operations.router import load_router_config

ROOT = Path(__file__).resolve().parent.parent
ZENOH_DIR = ROOT / "deploy" / "zenoh"
PASSWORD = {  # user -> password in the test credentials file
    "router.site-a": "pw-site-a",
    "router.site-b": "pw-site-b",
    "router.central": "pw-central",
    "controller.mill": "pw-ctl-mill",
    "controller.ball": "pw-ctl-ball",
    "controller.rod": "pw-ctl-rod",
    "monitor-1": "pw-mon-1",
    "monitor-2": "pw-mon-2",
    "approver": "pw-approver",
    "viewer": "pw-viewer",
    "stranger": "pw-stranger",
}
NAMES = tuple(PASSWORD)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def write_credentials(path: Path) -> Path:
    path.write_text("".join(f"{u}:{p}\n" for u, p in PASSWORD.items()))
    return path


def router_copy(
    source: Path,
    dest: Path,
    certs: Path,
    credentials: Path,
    port: int,
    name: str,
    central_port: int | None = None,
) -> Path:
    """Copy a shipped router file with the test's paths, password and ports."""
    text = source.read_text()
    text = text.replace("/etc/mpm/certs", str(certs))
    text = text.replace("/etc/mpm/zenoh/credentials.txt", str(credentials))
    text = text.replace('"CHANGE-ME"', json.dumps(PASSWORD[name]))
    text = text.replace("tls/0.0.0.0:7447", f"tls/127.0.0.1:{port}")
    text = text.replace("tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{port}")
    if central_port is not None:
        text = text.replace("tls/central.example.org:7447", f"tls/localhost:{central_port}")
    dest.write_text(text)
    return dest


def client_config(
    endpoint: str,
    certs: Path | None = None,
    name: str | None = None,
    user: str | None = None,
    password: str | None = None,
    timeout_ms: int = 3000,
) -> zenoh.Config:
    """A client-mode configuration: CA (TLS), client cert ``name`` (mTLS), credentials."""
    cfg: dict[str, Any] = {
        "mode": "client",
        "connect": {"endpoints": [endpoint], "timeout_ms": timeout_ms},
        "scouting": {"multicast": {"enabled": False}},
    }
    transport: dict[str, Any] = {}
    if certs is not None:
        tls: dict[str, Any] = {"root_ca_certificate": str(certs / "ca.pem")}
        if name is not None:
            tls |= {
                "connect_certificate": str(certs / f"{name}.pem"),
                "connect_private_key": str(certs / f"{name}.key"),
                "enable_mtls": True,
            }
        transport["link"] = {"tls": tls}
    if user is not None:
        pw = PASSWORD.get(user, "") if password is None else password
        transport["auth"] = {"usrpwd": {"user": user, "password": pw}}
    if transport:
        cfg["transport"] = transport
    return zenoh.Config.from_json5(json.dumps(cfg))


@contextmanager
def router(path: Path) -> Iterator[zenoh.Session]:
    session = zenoh.open(load_router_config(path))
    try:
        yield session
    finally:
        session.close()


@contextmanager
def sessions(*configs: zenoh.Config) -> Iterator[list[zenoh.Session]]:
    opened: list[zenoh.Session] = []
    try:
        for cfg in configs:
            opened.append(zenoh.open(cfg))
        yield opened
    finally:
        for s in opened:
            s.close()


class Inbox:
    """A subscriber's received ``(key, payload)`` pairs, with bounded waits."""

    def __init__(self) -> None:
        self.items: list[tuple[str, bytes]] = []
        self._cond = threading.Condition()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self._cond:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes()))
            self._cond.notify_all()

    def keys(self) -> list[str]:
        with self._cond:
            return [k for k, _ in self.items]

    def wait_for(self, pred: Callable[[list[tuple[str, bytes]]], bool], timeout: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: pred(self.items), timeout)


def wait_route(sender: zenoh.Session, inbox: Inbox, key: str, timeout: float = 10.0) -> None:
    """Put probes on ``key`` until ``inbox`` has one (routes are declared asynchronously)."""
    deadline = time.monotonic() + timeout
    n = 0
    while time.monotonic() < deadline:
        n += 1
        sender.put(key, f"probe-{n}")
        if inbox.wait_for(lambda items: any(k == key for k, _ in items), 0.1):
            return
    raise AssertionError(f"no route for {key} within {timeout} s")


def puts_then_fence(
    sender: zenoh.Session, inbox: Inbox, puts: list[tuple[str, str]], fence: str
) -> set[str]:
    """Send ``puts`` then a fence on an allowed key; return the keys that arrived before it.

    Samples from one session on one link arrive in order, so whatever of ``puts`` the
    router let through is in the inbox once the fence is.
    """
    with inbox._cond:
        inbox.items.clear()
    for key, value in puts:
        sender.put(key, value)
    token = f"fence-{time.monotonic_ns()}"
    sender.put(fence, token)
    assert inbox.wait_for(lambda items: (fence, token.encode()) in items, 10.0), "fence lost"
    return {k for k, v in inbox.items if v != token.encode()}


def puts_then_query_fence(
    sender: zenoh.Session, inbox: Inbox, puts: list[tuple[str, str]], fence: str
) -> set[str]:
    """Like :func:`puts_then_fence` for a sender that may put nothing: the fence is a query.

    The receiver of ``inbox`` must answer a queryable on ``fence`` (see
    :func:`fence_queryable`); the router handles a link's messages in order, so the puts
    it let through reach the receiver before the query does.
    """
    with inbox._cond:
        inbox.items.clear()
    for key, value in puts:
        sender.put(key, value)
    deadline = time.monotonic() + 10.0
    while not [r for r in sender.get(fence, timeout=2.0) if r.ok is not None]:
        # no route to the queryable yet: a dropped put stays dropped, so asking again
        # is safe; any put let through was still sent before this query
        assert time.monotonic() < deadline, "query fence unanswered"
        time.sleep(0.05)
    return {k for k, _ in inbox.items}


def fence_queryable(receiver: zenoh.Session, inbox: Inbox, key: str) -> zenoh.Queryable[None]:
    """A queryable on ``key`` that answers once what ``inbox`` holds is final."""

    def answer(query: zenoh.Query) -> None:
        query.reply(query.key_expr, b"fence")

    return receiver.declare_queryable(key, answer)


class MpmProcess:
    """``mpm ARGS`` as a real process whose JSON stdout lines are read into ``lines``;
    stopped (SIGTERM, then SIGKILL after 10 s) when ``stack`` closes."""

    def __init__(self, stack: ExitStack, *args: str) -> None:
        self.p = subprocess.Popen(
            [sys.executable, "-m", "monitor.cli", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            bufsize=1,
        )
        stack.callback(self.stop)
        self.lines = JsonLines(self.p.stdout)

    def stop(self) -> None:
        if self.p.poll() is None:
            self.p.terminate()
            try:
                self.p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
        assert self.p.stdout is not None
        self.p.stdout.close()
