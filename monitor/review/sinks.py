"""Where a recording goes: an ``.rrd`` file, a loopback gRPC server, a native viewer.

``--rrd PATH`` writes a file. ``--rerun serve`` hosts the live stream on
``127.0.0.1`` (``bind_ip`` to change it) for ``rerun --connect`` or the web viewer,
keeping at most ``server_memory_limit`` for late viewers (oldest data dropped first).
``--rerun spawn`` starts the native viewer, which needs a display; without one it is
a clear error, not a hang. File and live stream can be combined. Rerun itself is
imported only when a recording opens, so the command line can use the options cheaply.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from monitor.errors import MpmError

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb

__all__ = ["RERUN_MODES", "SinkOptions", "open_recording"]

RERUN_MODES = ("serve", "spawn")
"""The live sinks ``--rerun`` offers: a loopback server or the native viewer."""


@dataclass(frozen=True)
class SinkOptions:
    """Sinks of a recording.

    Attributes
    ----------
    rrd : file to write, or None.
    mode : ``"serve"``, ``"spawn"`` or None (no live stream).
    bind_ip : address the server binds (``serve``); loopback unless configured.
    port : gRPC port of the server or the spawned viewer.
    server_memory_limit : what the server keeps for late viewers.
    viewer_memory_limit : memory limit of a spawned viewer.
    """

    rrd: Path | None = None
    mode: str | None = None
    bind_ip: str = "127.0.0.1"
    port: int = 9876
    server_memory_limit: str = "512MiB"
    viewer_memory_limit: str = "2GiB"

    def __post_init__(self) -> None:
        if self.mode is not None and self.mode not in RERUN_MODES:
            raise MpmError(f"--rerun must be one of {', '.join(RERUN_MODES)}, got {self.mode!r}")

    @property
    def enabled(self) -> bool:
        return self.rrd is not None or self.mode is not None

    def check(self) -> None:
        """Fail early (before a long run) on a file that cannot be written or no display.

        Raises
        ------
        MpmError
            The file's directory does not exist; ``spawn`` without a display or
            without the ``rerun`` executable.
        """
        if self.rrd is not None and not Path(self.rrd).parent.exists():
            raise MpmError(f"{self.rrd}: directory {Path(self.rrd).parent} does not exist")
        if self.mode == "spawn":
            if not has_display():
                raise MpmError(
                    "--rerun spawn: no display (DISPLAY and WAYLAND_DISPLAY are unset); "
                    "use --rrd FILE and open it elsewhere, or --rerun serve"
                )
            if shutil.which("rerun") is None:
                raise MpmError("--rerun spawn: the `rerun` viewer executable is not on PATH")


def has_display() -> bool:
    """Whether a native viewer window can open here."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _server_sink() -> Any:
    """The sink class that serves a recording: ``RelayServerSink`` from rerun-sdk 0.47,
    ``GrpcServerSink`` before (the old name now warns that it is deprecated)."""
    import rerun as rr

    relay = getattr(rr, "RelayServerSink", None)
    return relay if relay is not None else rr.GrpcServerSink


def open_recording(
    app_id: str,
    recording_id: str,
    options: SinkOptions,
    blueprint: rrb.Blueprint | None,
) -> tuple[rr.RecordingStream, str | None]:
    """A recording stream with the requested sinks, and the live URL (or None).

    Raises
    ------
    MpmError
        ``spawn`` without a display or without the ``rerun`` executable, or a file
        that cannot be created.
    """
    import rerun as rr

    options.check()
    rec = rr.RecordingStream(app_id, recording_id=recording_id)
    sinks: list[Any] = []
    url: str | None = None
    if options.rrd is not None:
        sinks.append(rr.FileSink(str(options.rrd)))
    if options.mode == "serve":
        server = _server_sink()(
            bind_ip=options.bind_ip,
            port=options.port,
            server_memory_limit=options.server_memory_limit,
        )
        url = server.uri
        sinks.append(server)
    elif options.mode == "spawn":
        rr.spawn(port=options.port, connect=False, memory_limit=options.viewer_memory_limit)
        url = f"rerun+http://127.0.0.1:{options.port}/proxy"
        sinks.append(rr.GrpcSink(url))
    if sinks:
        rec.set_sinks(*sinks, default_blueprint=blueprint)
    return rec, url
