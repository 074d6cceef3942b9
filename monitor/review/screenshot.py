"""Render a recording headless with its default blueprint and save a PNG.

Uses the native viewer without a window (``rerun --headless``); on a machine without
a GPU it needs a software Vulkan driver (Debian: ``mesa-vulkan-drivers``). The
viewer listens on a free loopback port for the duration and is always shut down.
``python -m monitor.review.screenshot REC.rrd docs/review.png --time-h 5 --width 1280``
regenerates the README's picture (downscaled to a 256-colour palette, about 90 kB).
"""

from __future__ import annotations

import argparse
import socket
import time
from pathlib import Path

import rerun as rr

from monitor.review.layout import PLANT_TIME

__all__ = ["free_port", "render"]


def free_port() -> int:
    """A TCP port nothing listens on right now (bind port 0 and release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def render(
    rrd: Path,
    png: Path,
    *,
    window_size: str = "1600x1500",
    time_h: float | None = None,
    settle_s: float = 2.0,
) -> None:
    """Open ``rrd`` in a headless viewer, put the time cursor at ``time_h``, screenshot.

    Parameters
    ----------
    rrd : the recording (its default blueprint lays the views out).
    png : where the screenshot goes.
    window_size : logical size ``WxH`` of the viewer.
    time_h : plant time of the cursor (h), None to leave it where the viewer puts it.
    settle_s : seconds given to the viewer to fetch the chunks and draw.
    """
    viewer = rr.Viewer.spawn(
        headless=True,
        port=free_port(),
        hide_welcome_screen=True,
        extra_args=["--window-size", window_size],
    )
    try:
        viewer.open(str(Path(rrd).resolve()))
        if time_h is not None:
            viewer.set_time(PLANT_TIME, duration=time_h * 3600.0, play_state="paused")
        time.sleep(settle_s)
        viewer.save_screenshot(str(Path(png).resolve()))
    finally:
        viewer.quit()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rrd", type=Path)
    parser.add_argument("png", type=Path)
    parser.add_argument("--time-h", type=float, default=None)
    parser.add_argument("--window-size", default="1600x1500")
    parser.add_argument("--width", type=int, help="downscale to this width, 256 colours")
    args = parser.parse_args()
    render(args.rrd, args.png, window_size=args.window_size, time_h=args.time_h)
    if args.width:
        from PIL import Image

        img = Image.open(args.png).convert("RGB")
        size = (args.width, round(img.height * args.width / img.width))
        small = img.resize(size, Image.Resampling.LANCZOS)
        palette = small.quantize(256, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
        palette.save(args.png, optimize=True)


if __name__ == "__main__":
    main()
