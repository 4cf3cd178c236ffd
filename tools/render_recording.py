"""Render a recording.rrd to PNG in rerun's own (headless) viewer, to look at its layout.

    python tools/render_recording.py RUN/recording.rrd OUT.png [--time 0.3] [--views DIR]

Starts ``rerun --headless`` (rerun 0.41) on the loopback interface with a fresh viewer
state (a viewer that remembers another refgov recording would show that one's layout:
the viewer keys blueprints by application id), opens the file, pauses the time cursor
at ``--time`` seconds and saves a screenshot of the whole viewer (1920 x 1080); with
``--views DIR`` also one PNG per view. Prints each view's class, name and any problem
the viewer reports for it. Needs a Vulkan adapter: on a machine without a GPU, Mesa's
software one (Debian package ``mesa-vulkan-drivers``).
"""

from __future__ import annotations

import argparse
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

START_S = 30.0  # the viewer's start-up and the file's loading, at most
SIZE = "1920x1080"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _viewer_exe() -> str:
    import rerun_cli  # the binary itself: the `rerun` script would leave it running

    return os.path.join(os.path.dirname(rerun_cli.__file__), "rerun")


def _wait(condition, what: str):
    deadline = time.monotonic() + START_S
    while time.monotonic() < deadline:
        try:
            value = condition()
        except Exception:  # the viewer is not up yet
            value = None
        if value:
            return value
        time.sleep(0.3)
    raise SystemExit(f"render_recording: the viewer did not {what} within {START_S:g} s")


def render(rrd: Path, out: Path, time_s: float, views_dir: Path | None) -> list[str]:
    from rerun.experimental import ViewerClient

    port = _free_port()
    home = tempfile.mkdtemp(prefix="refgov-viewer-")
    env = dict(os.environ, CI="1", HOME=home, XDG_DATA_HOME=f"{home}/data")
    env.update(XDG_CONFIG_HOME=f"{home}/config", XDG_CACHE_HOME=f"{home}/cache")
    args = [_viewer_exe(), "--bind", "127.0.0.1", "--port", str(port), "--headless"]
    args += ["--renderer", "vulkan", "--window-size", SIZE, "--hide-welcome-screen"]
    log = open(Path(home) / "viewer.log", "w")  # noqa: SIM115 (closed below)
    viewer = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=log, env=env)
    try:
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        client = _wait(
            lambda: ViewerClient.connect(url) if viewer.poll() is None else None, "start"
        )
        client.get_state()
        client.open(str(rrd.resolve()))
        _wait(
            lambda: (s := client.get_state()) and not s.loading and s.recordings[0].timelines,
            "load the file",
        )
        client.set_time("time", duration=time_s, play_state="paused")
        time.sleep(1.0)  # a few frames for the plots to fetch their data
        client.save_screenshot(str(out.resolve()))
        lines = []
        for view in client.get_state().views:
            problems = "; ".join(f"{r.severity}: {r.summary}" for r in view.reports)
            if views_dir is not None and view.visible:
                name = re.sub(r"[^A-Za-z0-9]+", "_", view.name)[:40].strip("_")
                try:
                    client.save_screenshot(str((views_dir / f"{name}.png").resolve()), view.view_id)
                except ConnectionError:  # the viewer paints no view behind an inactive tab
                    problems = problems or "not painted (behind a tab)"
            lines.append(f"{view.view_class}\t{view.name}\t{problems or 'ok'}")
        return lines
    finally:
        viewer.terminate()
        viewer.wait(10)
        log.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("rrd", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--time", type=float, default=0.3, help="time cursor, s")
    parser.add_argument("--views", type=Path, default=None, help="also one PNG per view here")
    args = parser.parse_args(argv)
    if not args.rrd.is_file():
        print(f"render_recording: {args.rrd} is not a file", file=sys.stderr)
        return 2
    if args.views is not None:
        args.views.mkdir(parents=True, exist_ok=True)
    for line in render(args.rrd, args.out, args.time, args.views):
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
